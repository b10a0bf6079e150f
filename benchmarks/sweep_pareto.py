"""Accuracy against size, as a user runs it: ``ddt-lightning sweep --config sweeps/cartpole_pareto.yaml``.

    python -m benchmarks.sweep_pareto [--workdir DIR] [--figure docs/pareto-cartpole.png] [--results PATH]

It runs ``python -m ddt_lightning sweep --config sweeps/cartpole_pareto.yaml`` (its 20 trials, one worker: the
command's default) in a fresh working folder, which holds the MLflow store, the study journal and the data cache, so
the time includes making the data. It reports the call's wall time and, from the parent run's
``pareto_front.json``, each front point's effective internal nodes, val/pref_acc, EPIC distance and child run.
``--figure`` copies the parent run's ``figures/pareto_front.png`` there (relative to the repository root).

Targets: under 600 s, with a front of at least 3 points (distinct values: trials with equal values share a point). The result is merged into ``benchmarks/results.json`` as
the section ``sweep_pareto``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.policy_cartpole import ROOT, environment, run_command
from benchmarks.results_store import RESULTS_PATH, command_line, write_section

SWEEP_FILE = "sweeps/cartpole_pareto.yaml"
TARGETS = {"seconds": 600.0, "front_points": 3}


def parent_front(workdir: Path, figure: Path | None) -> dict[str, Any]:
    """The store's one sweep parent run: its id, trial counts and ``pareto_front.json``; its figure to ``figure``."""
    from mlflow.tracking import MlflowClient

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # a bar per tiny file read back
    client = MlflowClient(environment(workdir)["MLFLOW_TRACKING_URI"])
    experiments = [e.experiment_id for e in client.search_experiments()]
    (parent,) = client.search_runs(experiments, "tags.`ddt_sweep.role` = 'parent'")
    run_id = parent.info.run_id
    downloads = workdir / "downloads"
    downloads.mkdir(exist_ok=True)
    front = json.loads(Path(client.download_artifacts(run_id, "pareto_front.json", str(downloads))).read_text())
    if figure is not None:
        shutil.copyfile(client.download_artifacts(run_id, "figures/pareto_front.png", str(downloads)), figure)
    counts = {key.split("/", 1)[1]: int(value) for key, value in parent.data.metrics.items()
              if key.startswith("trials/") and value}
    return {"parent_run_id": run_id, "trials": counts, "objectives": front["objectives"], "front": front["trials"]}


def main(argv: list[str] | None = None) -> int:
    """Run the sweep in a fresh folder, read its front, merge the section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", help="an empty or new working folder (default: a fresh temporary one)")
    parser.add_argument("--figure", help="copy the front's figure here, relative to the repository root")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="sweep-pareto-") as temporary:
        workdir = Path(args.workdir or temporary).resolve()
        if workdir.exists() and any(workdir.iterdir()):
            parser.error(f"--workdir must be an empty or new folder but got {str(workdir)!r}.")
        workdir.mkdir(parents=True, exist_ok=True)
        arguments = ["sweep", "--config", str(ROOT / SWEEP_FILE)]
        seconds = run_command(arguments, workdir, workdir / "sweep.log")
        found = parent_front(workdir, ROOT / args.figure if args.figure else None)
    metrics = [objective["metric"] for objective in found["objectives"]]
    points = {tuple(row[metric] for metric in metrics) for row in found["front"]}
    section: dict[str, Any] = {"sweep_command": f"ddt-lightning sweep --config {SWEEP_FILE}", "workers": 1,
                               "seconds": seconds, **found, "front_size": len(found["front"]),
                               "front_points": len(points)}
    section["targets"] = {"seconds_lt_600": seconds < TARGETS["seconds"],
                          "front_points_ge_3": section["front_points"] >= TARGETS["front_points"]}
    path = write_section("sweep_pareto", section, command_line("benchmarks.sweep_pareto", argv), args.results)
    trials = ", ".join(f"{count} {state.upper()}" for state, count in section["trials"].items())
    print(f"{trials} trials in {seconds:.0f} s; Pareto front of {section['front_size']} trials at "
          f"{section['front_points']} points: "
          + ", ".join(f"trial {row['trial']} ({row['effective_nodes']:.0f} nodes, {row['val/pref_acc']:.3f})"
                      for row in section["front"]))
    print(f"targets: {section['targets']}")
    print(f"wrote section sweep_pareto of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
