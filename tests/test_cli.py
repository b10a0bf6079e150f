"""End-to-end: the CLI trains a tiny CartPole tree and MLflow can read the run back."""

import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
from mlflow import MlflowClient

from conftest import CARTPOLE, tiny_cli_args
from ddt_lightning.cli import cli_main, main, readable_parser_error
from ddt_lightning.reward import load_reward


def tiny_fit_cli(tmp_path: Path, *extra: str):
    """Run a tiny fit in-process and return its CLI object."""
    return cli_main([
        "fit", "--config", CARTPOLE, *tiny_cli_args(cache_dir=tmp_path / "cache"),
        "--trainer.logger.init_args.tracking_uri", f"sqlite:///{tmp_path}/mlruns/mlflow.db", *extra,
    ])


def tiny_fit(tmp_path: Path, *extra: str) -> str:
    """Run a tiny fit in-process and return its MLflow run id."""
    return tiny_fit_cli(tmp_path, *extra).trainer.logger.run_id


@pytest.mark.slow
def test_fit_logs_params_metrics_config_and_checkpoint(in_tmp_path):
    run_id = tiny_fit(in_tmp_path)
    client = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db")
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    # The network's settings are logged under its config's keys, flattened by MLflowLogger.
    assert run.data.params["reward_net/class_path"] == "ddt_lightning.tree.SoftDecisionTree"
    assert run.data.params["reward_net/init_args/depth"] == "2" and run.data.params["lr"] == "0.001"
    assert run.data.params["num_train_pairs"] == "60"
    for key in ("train/loss", "val/loss", "val/pref_acc", "val/pref_acc_hard", "val/return_spearman",
                "test/pref_acc", "test/pref_acc_hard", "test/return_spearman"):
        assert key in run.data.metrics, key
    assert 0.0 <= run.data.metrics["test/pref_acc"] <= 1.0
    # What a sweep objective may name: every metric logged per validation epoch, and no other.
    from ddt_lightning.sweep.config import VALIDATION_METRICS

    assert sorted(key for key in run.data.metrics if key.startswith("val/")) == sorted(VALIDATION_METRICS)
    # One val/pref_acc per epoch.
    assert len(client.get_metric_history(run_id, "val/pref_acc")) == 2
    artifacts = {a.path for a in client.list_artifacts(run_id)}
    assert "config.yaml" in artifacts and "last" in artifacts
    config = client.download_artifacts(run_id, "config.yaml", str(in_tmp_path))
    text = Path(config).read_text()
    assert "depth: 2" in text and "num_train_pairs: 60" in text
    # Artifacts live under mlruns/, next to the database.
    assert run.info.artifact_uri.startswith((in_tmp_path / "mlruns").resolve().as_uri())


@pytest.mark.slow
def test_fit_runs_with_gradient_clipping_and_gradient_accumulation(in_tmp_path):
    cli = tiny_fit_cli(in_tmp_path, "--trainer.gradient_clip_val", "0.5", "--trainer.accumulate_grad_batches", "2",
                       "--test_after_fit", "false")
    # 60 pairs in batches of 32 are 2 batches an epoch: one optimizer step an epoch when accumulating 2, over 2 epochs.
    assert cli.trainer.global_step == 2 and cli.trainer.gradient_clip_val == 0.5
    run = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db").get_run(cli.trainer.logger.run_id)
    assert run.info.status == "FINISHED" and "val/pref_acc" in run.data.metrics


@pytest.mark.slow
def test_same_seed_gives_same_metrics(in_tmp_path):
    first = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db").get_run(tiny_fit(in_tmp_path)).data.metrics
    second = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db").get_run(tiny_fit(in_tmp_path)).data.metrics
    for key in ("train/loss", "val/loss", "test/pref_acc", "test/return_spearman"):
        assert first[key] == second[key], key


@pytest.mark.slow
def test_test_after_fit_can_be_switched_off_and_fit_says_which_run_it_wrote(in_tmp_path, capsys):
    run_id = tiny_fit(in_tmp_path, "--test_after_fit", "false")
    client = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db")
    run = client.get_run(run_id)
    assert "val/pref_acc" in run.data.metrics and "test/pref_acc" not in run.data.metrics
    experiment = client.get_experiment(run.info.experiment_id).name
    assert capsys.readouterr().out.splitlines()[-1] == (
        f"MLflow run {run_id} (experiment {experiment!r} in sqlite:///{in_tmp_path}/mlruns/mlflow.db); "
        "`ddt-lightning ui` shows it")


def test_validate_and_test_say_which_run_holds_their_metrics(in_tmp_path, tiny_cartpole, capsys):
    run_id = tiny_fit(in_tmp_path, "--test_after_fit", "false", "--trainer.max_epochs", "1")
    checkpoint = next((in_tmp_path / "mlruns").glob(f"*/{run_id}/checkpoints/last.ckpt"))
    client = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db")
    for command in ("validate", "test"):
        capsys.readouterr()
        cli = cli_main([command, "--config", CARTPOLE, *tiny_cartpole.cli_args(cache_dir=in_tmp_path / "cache"),
                        "--ckpt_path", str(checkpoint)])
        own = cli.trainer.logger.run_id
        assert own != run_id and f"{'val' if command == 'validate' else 'test'}/pref_acc" in \
            client.get_run(own).data.metrics
        assert capsys.readouterr().out.splitlines()[-1] == (
            f"MLflow run {own} (experiment 'cartpole' in sqlite:///mlruns/mlflow.db); "  # the config's store
            "`ddt-lightning ui` shows it"), command


@pytest.mark.slow
def test_tracking_uri_environment_variable_wins(in_tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{in_tmp_path}/elsewhere/mlflow.db")
    run_id = tiny_fit(in_tmp_path, "--test_after_fit", "false", "--trainer.max_epochs", "1")
    assert MlflowClient(f"sqlite:///{in_tmp_path}/elsewhere/mlflow.db").get_run(run_id).info.status == "FINISHED"


@pytest.mark.slow
def test_validate_test_and_predict_from_a_checkpoint(in_tmp_path, tiny_cartpole):
    run_id = tiny_fit(in_tmp_path, "--test_after_fit", "false")
    checkpoint = next((in_tmp_path / "mlruns").glob(f"*/{run_id}/checkpoints/last.ckpt"))
    common = ["--config", CARTPOLE, *tiny_cartpole.cli_args(cache_dir=in_tmp_path / "cache"),
              "--trainer.logger", "false", "--ckpt_path", str(checkpoint)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.resetwarnings()  # not pytest's filters (they ignore the known warnings too): only the command's
        warnings.simplefilter("always")
        validated = cli_main(["validate", *common]).trainer.callback_metrics
    # The checkpoint's ModelCheckpoint state lands in the validate run's own folder; the command says nothing of it.
    assert not [w for w in caught if "dirpath has changed" in str(w.message)]
    testing = cli_main(["test", *common])
    tested = testing.trainer.callback_metrics
    # last.ckpt holds the weights the fit's final validation scored, so validating them again gives its number.
    logged = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db").get_run(run_id).data.metrics
    assert float(validated["val/pref_acc"]) == pytest.approx(logged["val/pref_acc"], abs=1e-6)
    # Testing scores the checkpoint's tree on the test pairs, as a pair-by-pair count does.
    from test_diagnostics_reward_nets import hand_pref_acc

    with torch.no_grad():
        by_hand = hand_pref_acc(load_reward(checkpoint).net, testing.datamodule)
    assert float(tested["test/pref_acc"]) == pytest.approx(by_hand, abs=1e-6) and "test/pref_acc" not in logged
    predicting = cli_main(["predict", *common, "--return_predictions", "true"])
    batch = predicting.trainer.predict_loop.predictions[0]
    # The predicted rewards are the checkpoint's tree on the first batch's states, zero on padding.
    states = next(iter(predicting.datamodule.predict_dataloader()))["states"]
    net, mask = load_reward(checkpoint).net, batch["mask"]
    with torch.no_grad():
        torch.testing.assert_close(batch["soft_reward"], net(states) * mask)
        torch.testing.assert_close(batch["hard_reward"], net.hard_reward(states) * mask)
    assert set(batch["hard_reward"].unique().tolist()) <= {0.0, 1.0}


UNION = "Does not validate against any of the Union subtypes Subtypes: "
NOT_NONE = " - Expected a <class 'NoneType'> Given value type: <class 'dict'> Given value: {}"


def test_a_class_or_none_refusal_is_cut_to_the_classs_reason_but_a_union_of_classes_keeps_every_reason():
    section = f"Parser key \"data\": {UNION}[<class 'a.D'>, <class 'NoneType'>] Errors: - "
    assert readable_parser_error(f"{section}flip_rate must be in [0, 1) but got 1.0.{NOT_NONE}") == (
        "Parser key \"data\": flip_rate must be in [0, 1) but got 1.0.")
    # Inside it, a union of two classes: each class's reason may be the one that matters, so nothing is cut.
    nested = f"{section}{UNION}[<class 'a.A'>, <class 'a.B'>] Errors: - A's reason - B's reason{NOT_NONE}"
    assert readable_parser_error(nested) == nested


def record_calls(monkeypatch, method: str) -> list[dict]:
    """Replace ``Trainer.<method>`` by a recorder of its keyword arguments; the signature stays, as LightningCLI
    builds the subcommand's flags from it."""
    import functools

    import lightning.pytorch as pl

    calls = []

    @functools.wraps(getattr(pl.Trainer, method))
    def record(self, *args, **kwargs):
        calls.append(kwargs)

    monkeypatch.setattr(pl.Trainer, method, record)
    return calls


@pytest.mark.parametrize("subcommand", ["validate", "test", "predict"])
def test_evaluation_loads_its_checkpoint_weights_only(in_tmp_path, tiny_cartpole, monkeypatch, subcommand):
    # The CLI's own loader refuses a checkpoint with pickled code first, so no file can show Lightning's setting:
    # the call's arguments are read instead.
    calls = record_calls(monkeypatch, subcommand)
    run_id = tiny_fit(in_tmp_path, "--test_after_fit", "false")
    checkpoint = next((in_tmp_path / "mlruns").glob(f"*/{run_id}/checkpoints/last.ckpt"))
    cli_main([subcommand, "--config", CARTPOLE, *tiny_cartpole.cli_args(cache_dir=in_tmp_path / "cache"),
              "--trainer.logger", "false", "--ckpt_path", str(checkpoint)])
    assert calls[-1]["weights_only"] is True and calls[-1]["ckpt_path"] == str(checkpoint)


def test_the_test_after_fit_scores_the_best_checkpoint(in_tmp_path, monkeypatch):
    tests = record_calls(monkeypatch, "test")
    tiny_fit(in_tmp_path)
    assert len(tests) == 1 and tests[0]["ckpt_path"] == "best" and tests[0]["weights_only"] is True


TREE = "--model.reward_net.init_args."
BAD_SETTINGS = [
    ([TREE + "depth", "0"], "error: depth must be an integer >= 1 but got 0."),
    ([TREE + "num_classes", "1"], "error: num_classes must be an integer >= 2 but got 1."),
    ([TREE + "reward_range", "[1.0, 0.0]"],
     "error: reward_range must be [r_min, r_max] with r_min < r_max but got [1.0, 0.0]."),
    ([TREE + "beta", "0"], "error: beta must be a finite number > 0 but got 0.0."),
    (["--data.init_args.env_id", "Nope-v0"],
     "error: env_id must be a registered gymnasium environment id but got 'Nope-v0'."),
    (["--data.init_args.features", "[0, 9]"], "error: features must be indices in [0, 4) for CartPole-v1 but got [0, 9]."),
    (["--data.init_args.snippet_length", "31"], "error: snippet_length must be <= horizon (30) but got 31."),
    (["--data.init_args.val_fraction", "0.0"],
     "error: the val split must be non-empty (at least one of 12 trajectories) but got '0 trajectories'."),
]


@pytest.mark.parametrize(("override", "message"), BAD_SETTINGS)
def test_bad_settings_exit_non_zero_with_one_line(in_tmp_path, monkeypatch, capsys, tiny_cartpole, override,
                                                  message):
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", "fit", "--config", CARTPOLE,
                                      *tiny_cartpole.cli_args(cache_dir=in_tmp_path), *override])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    stderr = capsys.readouterr().err
    assert stderr.strip().splitlines()[-1] == message
    assert "Traceback" not in stderr


@pytest.mark.slow
def test_python_dash_m_runs_the_same_cli_and_fails_cleanly(in_tmp_path):
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", "fit", "--help"], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0 and "--model.reward_net" in result.stdout and "--test_after_fit" in result.stdout
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", "fit", "--config", CARTPOLE, TREE + "depth", "0"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == "error: depth must be an integer >= 1 but got 0."
    # A key or value jsonargparse refuses is one line too, without the ~50 lines of usage above it.
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", "fit", "--config", CARTPOLE, TREE + "dpeth", "3"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert result.stderr == ("error: Parser key \"model.reward_net\": Problem with given class_path "
                             "'ddt_lightning.SoftDecisionTree': Option 'dpeth' is not accepted\n")
