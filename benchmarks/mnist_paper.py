"""Train an MNIST config through the CLI, then score its best checkpoint on single MNIST test images.

    python -m benchmarks.mnist_paper --config configs/mnist.yaml
    python -m benchmarks.mnist_paper --config configs/mnist_digits.yaml --min-spearman 0.92 \\
        --min-pref-acc 0 --min-digit-acc 0 --max-seconds 600

Runs ``fit`` (which ends with ``test`` on the best checkpoint) exactly as ``ddt-lightning fit --config ...``
would, timing it.  Then it applies the best checkpoint's *hard* reward to every single test-split image of the
digit set and counts how often it equals that digit's true reward (for digits {0, 1}: how well it separates
0s from 1s), logs that as ``test/digit_acc_hard`` and the wall time as ``fit_wall_seconds`` to the same MLflow
run, prints every number beside its target, and merges them into ``benchmarks/results.json`` as the section
``<config stem>_fit``.  Extra arguments after ``--`` go to the CLI.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from benchmarks.results_store import RESULTS_PATH, command_line, write_section
from ddt_lightning.checkpoints import load_checkpoint, reward_net_from_checkpoint
from ddt_lightning.cli import cli_main
from ddt_lightning.data import SPLIT_CODES


def main(argv: list[str] | None = None) -> int:
    """Fit, score single test images, log to the run, merge the section; exit 1 when a target is missed."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/mnist.yaml")
    parser.add_argument("--min-pref-acc", type=float, default=0.99, help="target for test/pref_acc")
    parser.add_argument("--min-digit-acc", type=float, default=0.99, help="target for test/digit_acc_hard")
    parser.add_argument("--min-spearman", type=float, default=0.0, help="target for test/return_spearman")
    parser.add_argument("--max-seconds", type=float, default=180.0, help="target for the fit's wall time")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    parser.add_argument("cli_args", nargs="*", help="extra CLI arguments (after --)")
    args = parser.parse_args(argv)
    sys.argv = sys.argv[:1]  # the CLI reads only the arguments handed to it

    start = time.perf_counter()
    cli = cli_main(["fit", "--config", args.config, "--trainer.accelerator", "cpu", "--trainer.enable_progress_bar",
                    "false", *args.cli_args])
    wall = time.perf_counter() - start
    metrics = {key: float(value) for key, value in cli.trainer.callback_metrics.items() if key.startswith("test/")}

    data = cli.datamodule
    best = cli.trainer.checkpoint_callback.best_model_path
    reward_net = reward_net_from_checkpoint(load_checkpoint(best), best).eval()
    test_images = data.image_split == SPLIT_CODES["test"]
    labels = data.image_labels[test_images]
    with torch.no_grad():
        hard = reward_net.hard_reward(data.trajectories.states[test_images].flatten(start_dim=1))
    metrics["test/digit_acc_hard"] = float((hard == data.reward_table[labels]).float().mean())
    per_digit = {int(d): float((hard[labels == d] == data.reward_table[d]).float().mean()) for d in data.digits}

    logger = cli.trainer.logger
    # The diagnostics callback logs its test/* metrics (EPIC, correlations) straight to the run.
    logged = logger.experiment.get_run(logger.run_id).data.metrics
    metrics = {**{key: value for key, value in logged.items() if key.startswith("test/")}, **metrics}
    logger.experiment.log_metric(logger.run_id, "test/digit_acc_hard", metrics["test/digit_acc_hard"])
    logger.experiment.log_metric(logger.run_id, "fit_wall_seconds", wall)

    checks = [
        ("test/pref_acc", metrics.get("test/pref_acc", float("nan")), ">=", args.min_pref_acc),
        ("test/digit_acc_hard", metrics["test/digit_acc_hard"], ">=", args.min_digit_acc),
        ("test/return_spearman", metrics.get("test/return_spearman", float("nan")), ">=", args.min_spearman),
        ("fit wall seconds", wall, "<", args.max_seconds),
    ]
    print(f"run {logger.run_id} (experiment {logger.experiment_id}), best checkpoint {best}")
    print(f"hard reward on {int(test_images.sum())} single test images, accuracy per digit: "
          + ", ".join(f"{d}: {a:.4f}" for d, a in per_digit.items()))
    failed = False
    for name, value, relation, target in checks:
        ok = value >= target if relation == ">=" else value < target
        failed |= not ok
        print(f"{name} = {value:.4f} (target {relation} {target}: {'met' if ok else 'MISSED'})")
    section = {"config": args.config, "cli_args": args.cli_args, "run_id": logger.run_id, "metrics": metrics,
               "digit_acc_hard_by_digit": {str(d): a for d, a in per_digit.items()},
               "test_images": int(test_images.sum()), "fit_seconds": wall}
    name = f"{Path(args.config).stem}_fit"
    path = write_section(name, section, command_line("benchmarks.mnist_paper", argv), args.results)
    print(f"wrote section {name} of {path}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
