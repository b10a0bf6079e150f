"""Sweep benchmark: a 20-trial CartPole sweep against the paper config, and 1 vs 2 workers on a 12-trial study.

Run from the repository root (each part in its own fresh folder under ``--out``)::

    python -m benchmarks.sweep_bench                 # both parts
    python -m benchmarks.sweep_bench --part budget   # 20 trials + the paper config's best val/pref_acc
    python -m benchmarks.sweep_bench --part workers  # 12 trials with 1 worker, then with 2; prints the ratio

Targets: the 20-trial sweep in under 600 s with a best val/pref_acc >= the paper config's, and
2 workers in at most 0.65x the wall time of 1 worker (the median ratio over ``--repeats`` side-by-side runs).
Each part merges its numbers into ``benchmarks/results.json`` as the section ``sweep_budget`` or ``sweep_workers``.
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

from benchmarks.results_store import RESULTS_PATH, command_line, write_section

SWEEP_FILE = "sweeps/cartpole.yaml"
PAPER_CONFIG = "configs/cartpole.yaml"


def _environment(folder: Path) -> dict[str, str]:
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{folder.resolve()}/mlflow.db")
    env["PYTHONPATH"] = os.getcwd() + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(command: list[str], env: dict[str, str], log: Path) -> tuple[float, float]:
    """Run ``command``; its wall and CPU seconds."""
    started, cpu = time.perf_counter(), _cpu_seconds()
    with open(log, "w") as handle:
        subprocess.run(command, env=env, stdout=handle, stderr=subprocess.STDOUT, check=True)
    seconds, cpu = time.perf_counter() - started, _cpu_seconds() - cpu
    # CPU over wall time shows how many cores the run kept busy (about 1 per worker on a quiet machine).
    print(f"  {' '.join(command[3:])}: {seconds:.0f} s wall, {cpu:.0f} s CPU", flush=True)
    return seconds, cpu


def _sweep(folder: Path, study: str, trials: int, workers: int) -> tuple[float, float]:
    folder.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "ddt_lightning", "sweep", "--config", SWEEP_FILE, "--n-trials", str(trials),
               "--study-name", study, "--storage", str(folder / f"{study}.journal"), "--workers", str(workers)]
    return _timed(command, _environment(folder), folder / f"{study}.log")


def _trials_run(folder: Path, study: str) -> dict[str, float]:
    """What the study ran: its complete and pruned trials, and their summed run time (s). Two workers need not run
    what one does: once trials run side by side, TPE samples beside running ones, so later trials differ."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    from ddt_lightning.sweep.trials import count_trials

    storage = JournalStorage(JournalFileBackend(str(folder / f"{study}.journal")))
    trials = optuna.load_study(study_name=study, storage=storage).get_trials(deepcopy=False)
    counts = count_trials(trials)
    finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    return {"complete": counts[TrialState.COMPLETE], "pruned": counts[TrialState.PRUNED],
            "trial_seconds": sum((t.datetime_complete - t.datetime_start).total_seconds() for t in finished)}


def _best_value(folder: Path, experiment: str, run_filter: str) -> float:
    client = MlflowClient(f"sqlite:///{folder.resolve()}/mlflow.db")
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], run_filter)
    return max(max(m.value for m in client.get_metric_history(r.info.run_id, "val/pref_acc")) for r in runs)


def budget(out: Path) -> dict:
    """The 20-trial sweep's wall time and best val/pref_acc, beside the paper config's best epoch."""
    folder = out / "budget"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    paper_seconds, _ = _timed([sys.executable, "-m", "ddt_lightning", "fit", "--config", PAPER_CONFIG,
                               "--trainer.accelerator", "cpu"],
                              _environment(folder), folder / "paper.log")
    paper = _best_value(folder, "cartpole", "")
    seconds, cpu = _sweep(folder, "bench-20", 20, 1)
    best = _best_value(folder, "cartpole-sweep", "tags.`ddt_sweep.role` = 'trial'")
    print(f"paper config: best-epoch val/pref_acc {paper:.4f} ({paper_seconds:.0f} s)")
    print(f"20-trial sweep: {seconds:.0f} s (target < 600 s), best val/pref_acc {best:.4f} "
          f"(target >= {paper:.4f}): {'met' if seconds < 600 and best >= paper else 'MISSED'}")
    return {"trials": 20, "seconds": seconds, "cpu_seconds": cpu, "best_val_pref_acc": best,
            "paper_best_val_pref_acc": paper, "paper_seconds": paper_seconds}


def workers(out: Path, repeats: int) -> dict:
    """Wall time of a 12-trial study with 1 worker and with 2, side by side ``repeats`` times; the median ratio."""
    folder = out / "workers"
    shutil.rmtree(folder, ignore_errors=True)
    rounds = []
    for repeat in range(repeats):
        (one, one_cpu), (two, two_cpu) = (_sweep(folder, f"bench-12-w1-r{repeat}", 12, 1),
                                          _sweep(folder, f"bench-12-w2-r{repeat}", 12, 2))
        ran = {workers: _trials_run(folder, f"bench-12-w{workers}-r{repeat}") for workers in (1, 2)}
        rounds.append({"one_worker_seconds": one, "two_workers_seconds": two, "one_worker_cpu_seconds": one_cpu,
                       "two_workers_cpu_seconds": two_cpu, "ratio": two / one, "one_worker_trials": ran[1],
                       "two_workers_trials": ran[2]})
        print(f"12-trial study, repeat {repeat}: 1 worker {one:.0f} s, 2 workers {two:.0f} s, ratio {two / one:.2f}; "
              f"complete trials {ran[1]['complete']} and {ran[2]['complete']}, summed trial time "
              f"{ran[1]['trial_seconds']:.0f} s and {ran[2]['trial_seconds']:.0f} s", flush=True)
    median = statistics.median(r["ratio"] for r in rounds)
    print(f"12-trial study: median ratio over {repeats} repeats {median:.2f} (target <= 0.65): "
          f"{'met' if median <= 0.65 else 'MISSED'}")
    return {"trials": 12, "repeats": rounds, "median_ratio": median}


def main(argv: list[str] | None = None) -> None:
    """Run the chosen parts, merging each one's section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("budget", "workers", "all"), default="all")
    parser.add_argument("--repeats", type=int, default=3, help="side-by-side repeats of the workers part")
    parser.add_argument("--out", default="mlruns/benchmarks/sweep", help="folder for the benchmark's stores")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the sections into")
    args = parser.parse_args(argv)
    out = Path(args.out)
    command = command_line("benchmarks.sweep_bench", argv)
    if args.part in ("budget", "all"):
        write_section("sweep_budget", budget(out), command, args.results)
    if args.part in ("workers", "all"):
        write_section("sweep_workers", workers(out, args.repeats), command, args.results)


if __name__ == "__main__":
    main()
