"""Planning on the MNIST digits reward, as a user runs it: ``policy`` with ``configs/policy_mnist.yaml``.

    python -m benchmarks.policy_mnist [--reward-ckpt CKPT] [--fit-args "..."] [-- extra policy arguments]

Without ``--reward-ckpt`` it first fits ``configs/mnist_digits.yaml`` (CPU) in a fresh working folder. Then it runs
``python -m ddt_lightning policy --config configs/policy_mnist.yaml --reward-ckpt <ckpt>`` in a fresh process whose
MLflow store is in that folder, and reports the whole call's wall time (start-up and MNIST reading included) and,
from the parent run's ``policy/results.json``, the mean % of the optimal true value of the plans on the soft and the
hard reward and of the random policy, over the config's grids.

The result is merged into ``benchmarks/results.json`` as the section ``policy_mnist``.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from benchmarks.policy_cartpole import ROOT, fit_reward, newest_parent_results, run_command
from benchmarks.results_store import RESULTS_PATH, command_line, write_section

POLICY_CONFIG = "configs/policy_mnist.yaml"
FIT_CONFIG = "configs/mnist_digits.yaml"
TARGETS = {"pct_optimal_soft": 95.0, "call_seconds": 60.0}


def mnist_root(config: str = FIT_CONFIG) -> Path:
    """A fit config's MNIST folder, which it names relative to the repository root, as an absolute path."""
    return (ROOT / yaml.safe_load((ROOT / config).read_text())["data"]["init_args"]["root"]).resolve()


def main(argv: list[str] | None = None) -> int:
    """Fit (unless given the checkpoint), run the planning call, merge the section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reward-ckpt", help="the MNIST digits reward (default: fit configs/mnist_digits.yaml)")
    parser.add_argument("--fit-args", default="", help="extra `fit` arguments for the reward it fits (quoted)")
    parser.add_argument("--workdir", help="working folder (default: a fresh temporary one)")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    parser.add_argument("policy_args", nargs="*", help="extra `policy` arguments (after --)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="policy-mnist-") as temporary:
        workdir = Path(args.workdir or temporary).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        reward = Path(args.reward_ckpt).resolve() if args.reward_ckpt else \
            fit_reward(FIT_CONFIG, workdir, [f"--data.init_args.root={mnist_root()}", *shlex.split(args.fit_args)])
        arguments = ["policy", "--config", str(ROOT / POLICY_CONFIG), "--reward-ckpt", str(reward), *args.policy_args]
        seconds = run_command(arguments, workdir, workdir / "policy-mnist.log")
        results = newest_parent_results(workdir)
    summary = results["summary"]
    section: dict[str, Any] = {
        "policy_command": " ".join(["python -m ddt_lightning", *(shlex.quote(arg) for arg in arguments)]).replace(
            str(ROOT / POLICY_CONFIG), POLICY_CONFIG),
        "reward_checkpoint": str(reward), "fitted_here": not args.reward_ckpt, "call_seconds": seconds,
        "parent_run_id": results["parent_run_id"], "settings": results["settings"],
        "pct_optimal": {key.split("/", 1)[1]: value for key, value in summary.items() if key.startswith("pct_")},
        "plan_seconds": summary["seconds"], "grids": summary["grids"],
    }
    section["targets"] = {
        "pct_optimal_soft_ge_95": section["pct_optimal"].get("soft", 0.0) >= TARGETS["pct_optimal_soft"],
        "call_lt_60_s": seconds < TARGETS["call_seconds"]}
    path = write_section("policy_mnist", section, command_line("benchmarks.policy_mnist", argv), args.results)
    print(f"% of optimal: {section['pct_optimal']}; call {seconds:.1f} s (planning {section['plan_seconds']:.2f} s)")
    print(f"targets: {section['targets']}")
    print(f"wrote section policy_mnist of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
