"""What ``ddt-lightning sweep`` prints, and what it imports before it trains."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from sweep_cartpole import write_sweep

REPO = Path(__file__).resolve().parents[1]
# Modules that only running trials needs: Lightning itself, and the sweep's modules that import it.
TRAINING_MODULES = ("ddt_lightning.cli", "ddt_lightning.sweep.objective", "ddt_lightning.sweep.worker",
                    "ddt_lightning.sweep.runs", "ddt_lightning.tracking", "optuna_integration")


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    env.pop("MLFLOW_TRACKING_URI", None)
    return env


def _sweep(folder: Path, *args: str) -> list[str]:
    """Run the command as a user would, with no terminal attached; return stdout and stderr lines together."""
    done = subprocess.run([sys.executable, "-m", "ddt_lightning", "sweep", *args], cwd=folder, env=_env(),
                          stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout
    return done.stdout.splitlines()


@pytest.mark.slow
def test_a_two_trial_sweep_prints_a_line_per_trial_and_the_summary(tmp_path):
    # test_after_fit on: each trial's fit would print a test table if the sweep let it.
    sweep = write_sweep(tmp_path, "console", 2, test_after_fit=True)
    lines = _sweep(tmp_path, "--config", str(sweep))
    assert len(lines) <= 25, "\n".join(lines)
    assert not [line for line in lines if "GPU available" in line or "Test metric" in line], "\n".join(lines)
    trial_lines = [line for line in lines if line.startswith("trial ") and "val/pref_acc=" in line]
    assert [line.split()[:3] for line in trial_lines] == [["trial", "0", "COMPLETE"], ["trial", "1", "COMPLETE"]]
    # Each line names the searched params by their short names and ends with the trial's seconds.
    assert all(" lr=" in line and " weight_decay=" in line and line.endswith("s") for line in trial_lines)
    assert any(line.startswith("study 'console': 2 COMPLETE; parent run ") for line in lines)
    # --verbose brings back the trials' own output: banners, checkpoint restores and test tables.
    verbose = _sweep(tmp_path, "--config", str(sweep), "--n-trials", "3", "--verbose")
    for expected in ("GPU available", "Restoring states from the checkpoint", "Test metric", "trial 2 COMPLETE"):
        assert any(expected in line for line in verbose), (expected, "\n".join(verbose))
    # Trials that finished before this sweep started count towards the bar but get no line.
    assert [line.split()[:3] for line in verbose if line.startswith("trial ") and "val/pref_acc=" in line] == [
        ["trial", "2", "COMPLETE"]]


def _imported(folder: Path, argv: list[str]) -> tuple[int, set[str]]:
    """Run the sweep command's ``main(argv)`` in a fresh interpreter; its exit code and the modules it imported."""
    code = (
        "import json, sys\n"
        "import ddt_lightning\n"
        "before = set(sys.modules)\n"
        "from ddt_lightning.sweep.command import main\n"
        "try:\n"
        f"    status = main({argv!r})\n"
        "except SystemExit as exit:\n"
        "    status = exit.code\n"
        "print(json.dumps([status, sorted(set(sys.modules) - before)]))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=folder, env=_env(), capture_output=True, text=True,
                          timeout=300)
    status, modules = json.loads(done.stdout.splitlines()[-1])
    return status, set(modules)


def test_help_and_a_bad_sweep_file_answer_without_importing_lightning(tmp_path):
    bad = write_sweep(tmp_path, "bad", 2)
    spec = yaml.safe_load(bad.read_text())
    spec["search_space"]["model.lr"]["low"] = 0.0  # a log range must start above 0
    bad.write_text(yaml.safe_dump(spec))
    for argv, expected in ((["--help"], 0), (["--config", str(bad)], 2)):
        status, modules = _imported(tmp_path, argv)
        assert status == expected
        # Beyond what importing the package itself costs, nothing of Lightning and nothing that trains.
        assert not {name for name in modules if name == "lightning" or name.startswith("lightning.")}, argv
        assert not set(TRAINING_MODULES) & modules, (argv, set(TRAINING_MODULES) & modules)
