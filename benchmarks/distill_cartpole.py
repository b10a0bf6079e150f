"""The MLP CartPole reward distilled into the paper's depth-2 tree, as a user runs it: ``distill`` with
``configs/distill_cartpole.yaml``, once per objective.

    python -m benchmarks.distill_cartpole [--teacher-ckpt CKPT] [--objectives preferences,regression]
                                          [--seeds 0,1,2,3,4]

Without ``--teacher-ckpt`` it first fits ``configs/cartpole_mlp.yaml`` (CPU) in a fresh working folder. Then, for
each objective, it runs ``python -m ddt_lightning distill --teacher-ckpt <ckpt> --config
configs/distill_cartpole.yaml --objective <name>`` in a fresh process whose MLflow store is in that folder, and
reports the whole call's wall time and, from the run's ``distill/results.json``, the student's fidelity to the
teacher on the held-out split (Spearman of trajectory returns, per-state Pearson, EPIC distance) and the test
preference accuracy of teacher and student. Each objective runs once per ``--seeds`` seed (the student's initial
weights, ``--seed``); the first seed's call is the headline, every seed's numbers are kept beside it.

The result is merged into ``benchmarks/results.json`` as the section ``distill_cartpole``.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.policy_cartpole import ROOT, environment, fit_reward, run_command
from benchmarks.results_store import RESULTS_PATH, command_line, write_section

DISTILL_CONFIG = "configs/distill_cartpole.yaml"
TEACHER_CONFIG = "configs/cartpole_mlp.yaml"
TARGETS = {"spearman": 0.95, "pref_acc_gap": 0.02}
# What is kept of every seed's call.
SEED_KEYS = ("seed", "spearman", "pearson", "epic_distance", "student_pref_acc", "pref_acc_gap", "targets")


def newest_distill_results(workdir: Path) -> dict[str, Any]:
    """``distill/results.json`` of the store's newest distill run."""
    import mlflow.artifacts
    from mlflow.tracking import MlflowClient

    from ddt_lightning.distill.command import RESULTS_ARTIFACT, TEACHER_CHECKPOINT_TAG

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # a bar per tiny file read back
    client = MlflowClient(environment(workdir)["MLFLOW_TRACKING_URI"])
    experiments = [e.experiment_id for e in client.search_experiments()]
    (run,) = client.search_runs(experiments, f"tags.`{TEACHER_CHECKPOINT_TAG}` != ''",
                                order_by=["attributes.start_time DESC"], max_results=1)
    return mlflow.artifacts.load_dict(f"{run.info.artifact_uri}/{RESULTS_ARTIFACT}")


def distill_call(workdir: Path, teacher: Path, objective: str, seed: int) -> dict[str, Any]:
    """Run one ``distill`` call and summarise it."""
    arguments = ["distill", "--teacher-ckpt", str(teacher), "--config", str(ROOT / DISTILL_CONFIG),
                 "--objective", objective, "--seed", str(seed)]
    seconds = run_command(arguments, workdir, workdir / f"distill-{objective}-seed{seed}.log")
    results = newest_distill_results(workdir)
    metrics = results["metrics"]
    gap = metrics["test/teacher_pref_acc"] - metrics["test/pref_acc"]
    return {
        "command": " ".join(["python -m ddt_lightning", *(shlex.quote(arg) for arg in arguments)]).replace(
            str(ROOT / DISTILL_CONFIG), DISTILL_CONFIG),
        "seed": seed, "call_seconds": seconds, "train_seconds": metrics["distill/seconds"], "run_id": results["run_id"],
        "spearman": metrics["distill/spearman"], "pearson": metrics["distill/pearson"],
        "epic_distance": metrics["distill/epic_distance"], "teacher_pref_acc": metrics["test/teacher_pref_acc"],
        "student_pref_acc": metrics["test/pref_acc"], "pref_acc_gap": gap, "final_loss": metrics["distill/loss"],
        "temperature": metrics.get("distill/temperature"), "steps": results["steps"],
        "targets": {"spearman_ge_0.95": metrics["distill/spearman"] >= TARGETS["spearman"],
                    "pref_acc_within_0.02": abs(gap) <= TARGETS["pref_acc_gap"]},
    }


def main(argv: list[str] | None = None) -> int:
    """Fit the teacher (unless given), distil it with each objective, merge the section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teacher-ckpt", help="the MLP reward (default: fit configs/cartpole_mlp.yaml)")
    parser.add_argument("--objectives", default="preferences,regression", help="comma-separated objectives")
    parser.add_argument("--seeds", default="0", help="comma-separated student seeds; the first is the headline")
    parser.add_argument("--workdir", help="working folder (default: a fresh temporary one)")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="distill-cartpole-") as temporary:
        workdir = Path(args.workdir or temporary).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        teacher = Path(args.teacher_ckpt).resolve() if args.teacher_ckpt else \
            fit_reward(TEACHER_CONFIG, workdir, [])
        fit_seconds = None if args.teacher_ckpt else time.perf_counter() - started
        section: dict[str, Any] = {"teacher_checkpoint": str(teacher), "fitted_here": not args.teacher_ckpt,
                                   "teacher_fit_seconds": fit_seconds,
                                   "objectives": {}}
        seeds = [int(seed) for seed in args.seeds.split(",")]
        for name in args.objectives.split(","):
            calls = [distill_call(workdir, teacher, name, seed) for seed in seeds]
            section["objectives"][name] = {**calls[0], "by_seed": [
                {key: call[key] for key in SEED_KEYS} for call in calls]}
    path = write_section("distill_cartpole", section, command_line("benchmarks.distill_cartpole", argv),
                         args.results)
    for name, call in section["objectives"].items():
        print(f"{name}: return Spearman {call['spearman']:.3f}, state Pearson {call['pearson']:.3f}, EPIC "
              f"{call['epic_distance']:.3f}; pref_acc teacher {call['teacher_pref_acc']:.3f}, student "
              f"{call['student_pref_acc']:.3f}; call {call['call_seconds']:.1f} s (training "
              f"{call['train_seconds']:.1f} s); targets {call['targets']}")
        for run in call["by_seed"][1:]:
            print(f"  seed {run['seed']}: return Spearman {run['spearman']:.3f}, |gap| {abs(run['pref_acc_gap']):.3f}")
    print(f"wrote section distill_cartpole of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
