"""Interrupted fits: resume into the same MLflow run with the same results; Ctrl-C marks the run KILLED."""

import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow import MlflowClient

from conftest import CARTPOLE, default_sigint, tiny_cli_args
from ddt_lightning.checkpoints import load_checkpoint
from ddt_lightning.checks import ConfigError
from ddt_lightning.cli import cli_main

EPOCHS = 6


def fit_args(folder: Path, *extra: str) -> list[str]:
    """The tiny fit made long enough (188 steps an epoch) that a kill lands in the middle of it."""
    tiny = tiny_cli_args(max_epochs=EPOCHS, num_trajectories=30, horizon=40, num_train_pairs=1500,
                         num_val_pairs=100, num_test_pairs=100, batch_size=8, cache_dir=folder / "cache")
    return ["fit", "--config", CARTPOLE, *tiny,
            "--trainer.logger.init_args.tracking_uri", f"sqlite:///{folder}/mlruns/mlflow.db", *extra]


def start_fit_and_wait_for_checkpoint(folder: Path) -> tuple[subprocess.Popen, Path]:
    """Start a fit in a subprocess and return once its first last.ckpt exists."""
    # Without MLFLOW_TRACKING_URI, which beats the flag: the fit would log, and checkpoint, elsewhere.
    env = {key: value for key, value in os.environ.items() if key != "MLFLOW_TRACKING_URI"}
    process = subprocess.Popen([sys.executable, "-m", "ddt_lightning", *fit_args(folder)], cwd=folder, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=default_sigint)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        found = list((folder / "mlruns").glob("cartpole/*/checkpoints/last.ckpt"))
        if found:
            return process, found[0]
        assert process.poll() is None, process.stderr.read()
        time.sleep(0.05)
    process.kill()
    raise AssertionError("no checkpoint appeared")


@pytest.mark.slow
def test_killed_fit_resumes_into_the_same_run_with_the_same_metrics(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    reference_dir, resumed_dir = tmp_path / "reference", tmp_path / "resumed"
    reference_dir.mkdir(), resumed_dir.mkdir()
    monkeypatch.chdir(reference_dir)
    reference = cli_main(fit_args(reference_dir))
    reference_metrics = MlflowClient(f"sqlite:///{reference_dir}/mlruns/mlflow.db").get_run(
        reference.trainer.logger.run_id).data.metrics

    process, checkpoint = start_fit_and_wait_for_checkpoint(resumed_dir)
    process.kill()  # SIGKILL mid-training: no clean-up runs, the MLflow run stays RUNNING
    process.wait()
    killed_run_id = checkpoint.parent.parent.name
    killed_epoch = load_checkpoint(checkpoint)["epoch"]
    assert killed_epoch < EPOCHS - 1

    monkeypatch.chdir(resumed_dir)
    resumed = cli_main(fit_args(resumed_dir, "--ckpt_path", "last"))
    client = MlflowClient(f"sqlite:///{resumed_dir}/mlruns/mlflow.db")
    # The resumed fit logged into the killed run, and that is the only run.
    assert resumed.trainer.logger.run_id == killed_run_id
    runs = client.search_runs([client.get_experiment_by_name("cartpole").experiment_id])
    assert [run.info.run_id for run in runs] == [killed_run_id]
    run = client.get_run(killed_run_id)
    assert run.info.status == "FINISHED"
    for key in ("train/loss", "val/loss", "val/pref_acc", "test/pref_acc", "test/loss", "test/return_spearman"):
        assert run.data.metrics[key] == pytest.approx(reference_metrics[key], abs=1e-6), key
    # Every epoch has exactly one val/pref_acc, before and after the interruption, equal to the uninterrupted fit's.
    history = sorted(client.get_metric_history(killed_run_id, "val/pref_acc"), key=lambda m: m.step)
    reference_history = sorted(MlflowClient(f"sqlite:///{reference_dir}/mlruns/mlflow.db").get_metric_history(
        reference.trainer.logger.run_id, "val/pref_acc"), key=lambda m: m.step)
    assert len(history) == EPOCHS
    assert [m.step for m in history] == [m.step for m in reference_history]
    assert [m.value for m in history] == pytest.approx([m.value for m in reference_history], abs=1e-6)


@pytest.mark.slow
def test_ctrl_c_marks_the_run_killed_and_keeps_the_last_checkpoint(tmp_path):
    process, checkpoint = start_fit_and_wait_for_checkpoint(tmp_path)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    # The shell's status for Ctrl-C (Lightning alone exits with 1), and a line on how to go on.
    assert process.returncode == 130, stderr[-2000:]
    assert stderr.strip().splitlines()[-1] == ("interrupted: the MLflow run is KILLED and its last checkpoint kept; add "
                                               "--ckpt_path last to the same command to resume it")
    run = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db").get_run(checkpoint.parent.parent.name)
    assert run.info.status == "KILLED", stderr[-2000:]
    assert checkpoint.is_file() and load_checkpoint(checkpoint)["epoch"] >= 0


def test_checkpoint_with_pickled_code_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    path = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "payload": Payload()}, path)
    with pytest.raises(ConfigError, match=r"^ckpt_path must be a checkpoint of tensors and plain containers \(it is "
                                          r"loaded with weights_only=True, so no code in it runs\) but got "
                                          r"'.*evil\.ckpt' \(Trying to load unsupported GLOBAL posix\.system whose "
                                          r"module posix is blocked\)\.$"):
        load_checkpoint(path)
    assert not marker.exists()


def test_corrupted_and_foreign_checkpoints_are_refused(tmp_path):
    good = tmp_path / "good.ckpt"
    torch.save({"state_dict": {"w": torch.ones(2)}}, good)
    assert torch.equal(load_checkpoint(good)["state_dict"]["w"], torch.ones(2))
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(good.read_bytes()[:64])
    with pytest.raises(ConfigError, match=r"^ckpt_path must be a readable checkpoint file but got '.*corrupt.ckpt'"):
        load_checkpoint(corrupt)
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"weights": torch.ones(2)}, foreign)
    with pytest.raises(ConfigError, match=r"^ckpt_path must be a Lightning checkpoint \(a dict with a 'state_dict'\)"):
        load_checkpoint(foreign)
    with pytest.raises(ConfigError, match=r"^ckpt_path must be an existing checkpoint file but got"):
        load_checkpoint(tmp_path / "missing.ckpt")


@pytest.mark.parametrize(("content", "reason"), [
    (b"hello: a text file\n", "it is neither a zip archive nor a legacy torch pickle"),
    (b"", "it is empty"),
    (pickle.dumps({"state_dict": {}}, protocol=4), "it is neither a zip archive nor a legacy torch pickle"),
])
def test_a_file_torch_save_did_not_write_is_refused_in_one_plain_line(tmp_path, content, reason):
    path = tmp_path / "notes.txt"
    path.write_bytes(content)
    with pytest.raises(ConfigError) as error:
        load_checkpoint(path, arg="--ckpt")
    assert str(error.value) == f"--ckpt must be a checkpoint file written by torch.save but got {str(path)!r} ({reason})."


def test_a_legacy_torch_save_file_still_loads(tmp_path):
    path = tmp_path / "legacy.ckpt"
    torch.save({"state_dict": {"w": torch.ones(2)}}, path, _use_new_zipfile_serialization=False)
    assert torch.equal(load_checkpoint(path)["state_dict"]["w"], torch.ones(2))


@pytest.mark.slow
def test_last_checkpoint_is_each_epochs_end_when_the_monitored_metric_stops_improving(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path}/mlruns/mlflow.db"
    args = ["fit", "--config", CARTPOLE, *tiny_cli_args(max_epochs=4, cache_dir=tmp_path / "cache"),
            "--trainer.logger.init_args.tracking_uri", uri, "--model.lr", "1e-12", "--test_after_fit", "false",
            "--trainer.logger.init_args.log_model", "all"]  # "all" uploads each checkpoint as it is written
    # A learning rate of 1e-12 keeps val/pref_acc where it starts: the best checkpoint is epoch 0's.
    run_id = cli_main(args).trainer.logger.run_id
    folder = next((tmp_path / "mlruns").glob(f"*/{run_id}/checkpoints"))
    assert [path.name for path in folder.glob("best-*.ckpt")] == ["best-epoch=0.ckpt"]
    last = load_checkpoint(folder / "last.ckpt")
    assert (last["epoch"], last["global_step"]) == (3, 8)  # 4 epochs of 2 batches; it stayed at (0, 2)
    client = MlflowClient(uri)
    uploaded = load_checkpoint(client.download_artifacts(run_id, "last/last.ckpt", str(tmp_path)))
    assert uploaded["epoch"] == 3  # the logger was told of it, as of Lightning's own saves
    # So a resume of the (as if killed) run has nothing left to train, and logs no epoch twice.
    client.set_terminated(run_id, "KILLED")
    resumed = cli_main([*args, "--ckpt_path", "last"])
    assert resumed.trainer.logger.run_id == run_id
    assert sorted(m.step for m in client.get_metric_history(run_id, "val/pref_acc")) == [1, 3, 5, 7]  # one an epoch
