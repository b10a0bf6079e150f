"""Evaluation metrics: each printed once after fit, and the same over two DDP processes (CPU, gloo) as over one."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from conftest import CARTPOLE
from ddt_lightning.cli import cli_main

REPO = Path(__file__).resolve().parents[1]
# Several evaluation batches per process: 20 validation pairs in batches of at most 8.
SMALL_EVAL_BATCHES = {"eval_batch_size": 8}
DDP = ["--trainer.strategy", "ddp", "--trainer.devices", "2", "--trainer.accelerator", "cpu"]
METRIC_ROW = re.compile(r"^\s*((?:val|test)/\S+)\s+(\S+)\s*$")


def table_rows(stdout: str) -> list[tuple[str, float]]:
    """(metric, value) of each row of the metric tables Lightning prints after validate/test."""
    return [(match[1], float(match[2])) for match in map(METRIC_ROW.match, stdout.splitlines()) if match]


@pytest.mark.slow
def test_the_table_after_fit_shows_each_test_metric_once(in_tmp_path, capsys, tiny_cartpole):
    cli_main(["fit", "--config", CARTPOLE, *tiny_cartpole.cli_args(max_epochs=1)])
    stdout = capsys.readouterr().out
    names = [name for name, _ in table_rows(stdout)]
    # One loader per split (pairs, then trajectories): one column, and each metric in one row of it.
    assert sorted(names) == ["test/loss", "test/pref_acc", "test/pref_acc_hard", "test/return_spearman"]
    assert "DataLoader 0" in stdout and "DataLoader 1" not in stdout


def run_cli(args: list[str], cwd: Path) -> str:
    """Run ``python -m ddt_lightning`` (DDP starts its second process from this command line); its stdout."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    env.pop("MLFLOW_TRACKING_URI", None)
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", *args], cwd=cwd, env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]
    return result.stdout


@pytest.mark.slow
def test_ddp_fit_logs_one_run_and_validates_like_one_process(tmp_path, tiny_cartpole):
    tiny = tiny_cartpole.cli_args(**SMALL_EVAL_BATCHES)
    # A high learning rate, so that two tiny epochs learn enough for accuracies away from 0 and 1.
    run_cli(["fit", "--config", CARTPOLE, *tiny, "--model.lr", "0.1", *DDP], tmp_path)
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("cartpole").experiment_id])
    assert run.info.status == "FINISHED"
    # The test and the diagnostics are written once, by the first process: one value of each of their metrics.
    for key in ("test/pref_acc", "test/epic_distance", "test/reliance_pole_angle"):
        assert len(client.get_metric_history(run.info.run_id, key)) == 1
    assert len(client.get_metric_history(run.info.run_id, "val/pref_acc")) == 2  # one per epoch
    artifacts = {artifact.path for artifact in client.list_artifacts(run.info.run_id)}
    assert {"figures", "alignment", "tree.txt", "tree.json", "config.yaml"} <= artifacts

    (checkpoint,) = (tmp_path / "mlruns").glob(f"*/{run.info.run_id}/checkpoints/best-*.ckpt")
    validate = ["validate", "--config", CARTPOLE, *tiny, "--trainer.logger", "false", "--ckpt_path", str(checkpoint)]
    one = dict(table_rows(run_cli(validate, tmp_path)))
    two = dict(table_rows(run_cli([*validate, *DDP], tmp_path)))
    assert set(one) == {"val/loss", "val/pref_acc", "val/pref_acc_hard", "val/return_spearman"}
    # Two processes each score their own half of the batches; summed and gathered, the metrics are the one run's.
    assert two == pytest.approx(one, abs=1e-6)
