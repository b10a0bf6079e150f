"""Sweep benchmark: a 20-trial CartPole sweep against the paper config, and 1 vs 2 workers on a 12-trial study.

Run from the repository root (each part in its own fresh folder under ``--out``)::

    python benchmarks/sweep_bench.py                 # both parts
    python benchmarks/sweep_bench.py --part budget   # 20 trials + the paper config's best val/pref_acc
    python benchmarks/sweep_bench.py --part workers  # 12 trials with 1 worker, then with 2; prints the ratio

Targets: the 20-trial sweep in under 600 s with a best val/pref_acc >= the paper config's, and
2 workers in at most 0.65x the wall time of 1 worker (the median ratio over ``--repeats`` side-by-side runs).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from mlflow.tracking import MlflowClient

SWEEP_FILE = "sweeps/cartpole.yaml"
PAPER_CONFIG = "configs/cartpole.yaml"


def _environment(folder: Path) -> dict[str, str]:
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{folder.resolve()}/mlflow.db")
    env["PYTHONPATH"] = os.getcwd() + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(command: list[str], env: dict[str, str], log: Path) -> float:
    started, cpu = time.perf_counter(), _cpu_seconds()
    with open(log, "w") as handle:
        subprocess.run(command, env=env, stdout=handle, stderr=subprocess.STDOUT, check=True)
    seconds = time.perf_counter() - started
    # CPU over wall time shows how many cores the run kept busy (about 1 per worker on a quiet machine).
    print(f"  {' '.join(command[3:])}: {seconds:.0f} s wall, {_cpu_seconds() - cpu:.0f} s CPU", flush=True)
    return seconds


def _sweep(folder: Path, study: str, trials: int, workers: int) -> float:
    folder.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "ddt_lightning", "sweep", "--config", SWEEP_FILE, "--n-trials", str(trials),
               "--study-name", study, "--storage", str(folder / f"{study}.journal"), "--workers", str(workers)]
    return _timed(command, _environment(folder), folder / f"{study}.log")


def _best_value(folder: Path, experiment: str, run_filter: str) -> float:
    client = MlflowClient(f"sqlite:///{folder.resolve()}/mlflow.db")
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], run_filter)
    return max(max(m.value for m in client.get_metric_history(r.info.run_id, "val/pref_acc")) for r in runs)


def budget(out: Path) -> None:
    """The 20-trial sweep's wall time and best val/pref_acc, beside the paper config's best epoch."""
    folder = out / "budget"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    paper_seconds = _timed([sys.executable, "-m", "ddt_lightning", "fit", "--config", PAPER_CONFIG,
                            "--trainer.accelerator", "cpu"],
                           _environment(folder), folder / "paper.log")
    paper = _best_value(folder, "cartpole", "")
    seconds = _sweep(folder, "bench-20", 20, 1)
    best = _best_value(folder, "cartpole-sweep", "tags.`ddt_sweep.role` = 'trial'")
    print(f"paper config: best-epoch val/pref_acc {paper:.4f} ({paper_seconds:.0f} s)")
    print(f"20-trial sweep: {seconds:.0f} s (target < 600 s), best val/pref_acc {best:.4f} "
          f"(target >= {paper:.4f}): {'met' if seconds < 600 and best >= paper else 'MISSED'}")


def workers(out: Path, repeats: int) -> None:
    """Wall time of a 12-trial study with 1 worker and with 2, side by side ``repeats`` times; the median ratio."""
    folder = out / "workers"
    shutil.rmtree(folder, ignore_errors=True)
    ratios = []
    for repeat in range(repeats):
        one = _sweep(folder, f"bench-12-w1-r{repeat}", 12, 1)
        two = _sweep(folder, f"bench-12-w2-r{repeat}", 12, 2)
        ratios.append(two / one)
        print(f"12-trial study, repeat {repeat}: 1 worker {one:.0f} s, 2 workers {two:.0f} s, ratio {two / one:.2f}",
              flush=True)
    median = statistics.median(ratios)
    print(f"12-trial study: median ratio over {repeats} repeats {median:.2f} (target <= 0.65): "
          f"{'met' if median <= 0.65 else 'MISSED'}")


def main() -> None:
    """Run the chosen parts."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("budget", "workers", "all"), default="all")
    parser.add_argument("--repeats", type=int, default=3, help="side-by-side repeats of the workers part")
    parser.add_argument("--out", default="mlruns/benchmarks/sweep", help="folder for the benchmark's stores")
    args = parser.parse_args()
    out = Path(args.out)
    if args.part in ("budget", "all"):
        budget(out)
    if args.part in ("workers", "all"):
        workers(out, args.repeats)


if __name__ == "__main__":
    main()
