"""The CartPole paper config end to end, as a user runs it: ``fit`` in a fresh process, then ``explain``.

    python -m benchmarks.cartpole_paper [--config configs/cartpole.yaml] [--no-explain] [-- extra CLI arguments]

Runs ``python -m ddt_lightning fit --config <config>`` in a subprocess whose working folder is a fresh
temporary one, so data generation (an empty cache), training, the test of the best checkpoint and the
diagnostics are all inside the timing, and a user's own ``mlruns/`` and cache are untouched. Then it reads the
single MLflow run the fit wrote and reports:

- seconds from process start to the first epoch whose ``val/pref_acc`` reaches 0.95 (from the timestamps MLflow
  keeps for every logged value), and to the end of ``fit`` (the process's exit);
- training pairs/s over the fit's epochs: training pairs times epochs, over the time between the first and the
  last epoch's ``val/pref_acc`` (validation included, since ``fit`` validates every epoch);
- the run's ``test/*`` metrics: preference accuracy, EPIC distance and feature reliance among them, and the
  reliance ratio of pole angle to cart position;
- with ``explain``: the seconds of ``python -m ddt_lightning explain`` on the best checkpoint, whole process, and
  the ``tree.txt`` it wrote; for ``configs/cartpole.yaml`` its tree figure is copied to ``docs/cartpole-tree.png``
  (the README's and docs/diagnostics.md's figure).

The result is merged into ``benchmarks/results.json`` as the section ``<config stem>_fit``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from benchmarks.results_store import RESULTS_PATH, command_line, write_section

ROOT = Path(__file__).resolve().parent.parent
PAPER_CONFIG = "configs/cartpole.yaml"
DOCS_TREE_FIGURE = "docs/cartpole-tree.png"  # the recorded run's tree, shown by the README and docs/diagnostics.md
TARGET_ACCURACY = 0.95


def _environment(workdir: Path) -> dict[str, str]:
    """This environment with the checkout importable and MLflow pointed at the fresh store in ``workdir``."""
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{workdir / 'mlruns' / 'mlflow.db'}")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def train_pairs_of(config: Path, cli_args: list[str]) -> int:
    """``data.init_args.num_train_pairs`` of the config, or of a ``--data.init_args.num_train_pairs`` argument."""
    pairs = int(yaml.safe_load(config.read_text())["data"]["init_args"]["num_train_pairs"])
    for index, arg in enumerate(cli_args):
        for flag in ("--data.init_args.num_train_pairs", "--data.num_train_pairs"):
            if arg.startswith(flag + "="):
                pairs = int(arg.split("=", 1)[1])
            elif arg == flag and index + 1 < len(cli_args):
                pairs = int(cli_args[index + 1])
    return pairs


def summarize_run(tracking_uri: str, started_at: float, ended_at: float, train_pairs: int) -> dict[str, Any]:
    """What the store's single run says about the fit, with times measured from ``started_at`` (Unix seconds).

    ``val/pref_acc`` is logged once per epoch; MLflow stamps each value with the time it was logged (ms).
    """
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(experiments) if experiments else []
    if len(runs) != 1:
        raise RuntimeError(f"the store {tracking_uri} must hold the fit's one run but holds {len(runs)}.")
    run = runs[0]
    history = sorted(client.get_metric_history(run.info.run_id, "val/pref_acc"), key=lambda m: (m.step, m.timestamp))
    seconds = [m.timestamp / 1000 - started_at for m in history]
    reached = next((i for i, m in enumerate(history) if m.value >= TARGET_ACCURACY), None)
    metrics = {key: value for key, value in sorted(run.data.metrics.items()) if key.startswith("test/")}
    angle, position = metrics.get("test/reliance_pole_angle"), metrics.get("test/reliance_cart_position")
    return {
        "run_id": run.info.run_id,
        "epochs": len(history),
        "train_pairs": train_pairs,
        "best_val_pref_acc": max((m.value for m in history), default=None),
        f"seconds_to_val_pref_acc_{TARGET_ACCURACY}": None if reached is None else seconds[reached],
        f"epochs_to_val_pref_acc_{TARGET_ACCURACY}": None if reached is None else reached + 1,
        "fit_seconds": ended_at - started_at,
        "train_pairs_per_s": (train_pairs * (len(history) - 1) / (seconds[-1] - seconds[0])
                              if len(history) >= 2 and seconds[-1] > seconds[0] else None),
        "metrics": metrics,
        "reliance_ratio": angle / position if angle is not None and position else None,
    }


def best_checkpoint(workdir: Path, run_id: str) -> Path:
    """The run's local best checkpoint (``mlruns/<experiment>/<run_id>/checkpoints/best-*.ckpt``)."""
    found = sorted((workdir / "mlruns").glob(f"*/{run_id}/checkpoints/best-*.ckpt"))
    if not found:
        raise RuntimeError(f"no best-*.ckpt of run {run_id} under {workdir / 'mlruns'}.")
    return found[-1]


def run_fit(config: Path, workdir: Path, cli_args: list[str], log: Path) -> tuple[float, float]:
    """Run ``fit`` in a fresh process in ``workdir``; its start and end as Unix seconds."""
    command = [sys.executable, "-m", "ddt_lightning", "fit", "--config", str(config), *cli_args]
    started = time.time()
    with open(log, "w") as handle:
        subprocess.run(command, cwd=workdir, env=_environment(workdir), stdout=handle, stderr=subprocess.STDOUT,
                       check=True)
    return started, time.time()


def run_explain(checkpoint: Path, workdir: Path, log: Path) -> float:
    """Seconds of ``explain`` on ``checkpoint`` in a fresh process, writing to ``workdir/explain``."""
    command = [sys.executable, "-m", "ddt_lightning", "explain", "--ckpt", str(checkpoint), "--out",
               str(workdir / "explain"), "--no-log"]
    started = time.perf_counter()
    with open(log, "w") as handle:
        subprocess.run(command, cwd=workdir, env=_environment(workdir), stdout=handle, stderr=subprocess.STDOUT,
                       check=True)
    return time.perf_counter() - started


def draws_docs_figure(config: Path, cli_args: list[str], results: str) -> bool:
    """Whether this run's tree figure is the README's: the paper config as it is, recorded into the results file."""
    return config == ROOT / PAPER_CONFIG and not cli_args and Path(results).resolve() == RESULTS_PATH.resolve()


def main(argv: list[str] | None = None) -> int:
    """Fit, read the run, optionally explain, and merge the section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=PAPER_CONFIG)
    parser.add_argument("--no-explain", action="store_true", help="skip timing `explain` on the best checkpoint")
    parser.add_argument("--workdir", default=None, help="working folder of the fit (default: a fresh temporary one)")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    parser.add_argument("cli_args", nargs="*", help="extra `fit` arguments (after --)")
    args = parser.parse_args(argv)
    config = Path(args.config).resolve()
    data = (yaml.safe_load(config.read_text()) or {}).get("data") if config.is_file() else None
    data_class = data.get("class_path", "") if isinstance(data, dict) else ""
    # The section is named after the config, so an MNIST config would overwrite benchmarks.mnist_paper's section
    # with a record of another shape.
    if not data_class.endswith("GymPreferenceDataModule"):
        parser.error(f"--config must be a fit config whose data is ddt_lightning.data.GymPreferenceDataModule "
                     f"(MNIST configs: benchmarks.mnist_paper) but got {args.config!r}.")
    with tempfile.TemporaryDirectory(prefix="cartpole-paper-") as temporary:
        workdir = Path(args.workdir or temporary).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        started, ended = run_fit(config, workdir, args.cli_args, workdir / "fit.log")
        section = {"config": args.config, "cli_args": args.cli_args,
                   **summarize_run(_environment(workdir)["MLFLOW_TRACKING_URI"], started, ended,
                                   train_pairs_of(config, args.cli_args))}
        if not args.no_explain:
            section["explain_seconds"] = run_explain(best_checkpoint(workdir, section["run_id"]), workdir,
                                                     workdir / "explain.log")
            section["tree_txt"] = (workdir / "explain" / "tree.txt").read_text()
            if draws_docs_figure(config, args.cli_args, args.results):
                shutil.copy(workdir / "explain" / "figures" / "tree.png", ROOT / DOCS_TREE_FIGURE)
    name = f"{config.stem}_fit"
    path = write_section(name, section, command_line("benchmarks.cartpole_paper", argv), args.results)
    for key, value in section.items():
        if key != "metrics":
            print(f"{key}: {value}")
    for key, value in section["metrics"].items():
        print(f"{key}: {value:.4f}")
    print(f"wrote section {name} of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
