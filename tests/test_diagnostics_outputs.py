"""Every diagnostic file gets written, for vector and image inputs, by the callback and by `explain`."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from ddt_lightning.data import PreferenceData, PreferenceDataModule
from ddt_lightning.data.pairs import sample_preference_pairs
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.diagnostics.outputs import write_diagnostics
from ddt_lightning.diagnostics.rules import load_tree_json
from ddt_lightning.explain import datamodule_from
from ddt_lightning.explain import main as explain_main
from ddt_lightning.explain import run_id_of
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.tree import SoftDecisionTree

VECTOR_FILES = {"tree.txt", "tree_full.txt", "tree.json", "tree_effective.json", "figures/tree.png",
                "figures/tree_full.png",
                "figures/routing_maps.png", "figures/reward_maps.png",
                "figures/returns_scatter.png", "alignment/report.json", "alignment/report.md"}


class TinyImages(PreferenceDataModule):
    """Trajectories of random ``shape`` images (1x4x5 by default) whose true reward is their class (0 or 1)."""

    def __init__(self, shape: tuple[int, int, int] = (1, 4, 5)) -> None:
        super().__init__(batch_size=8, eval_batch_size=64)
        generator = torch.Generator().manual_seed(0)
        self.shape = shape
        self.labels = torch.randint(0, 2, (6 * 8,), generator=generator)
        self.images = torch.rand(6 * 8, *shape, generator=generator) + self.labels[:, None, None, None]

    @property
    def state_labels(self) -> torch.Tensor:
        return self.labels

    def build(self):
        trajectories = TrajectorySet.from_padded(self.images.reshape(6, 8, *self.shape),
                                                 true_rewards=self.labels.reshape(6, 8).float())
        split = torch.tensor([0, 0, 1, 1, 2, 2])
        generator = torch.Generator().manual_seed(0)
        pairs = [sample_preference_pairs(trajectories, torch.nonzero(split == code).flatten(), 6, 3,
                                         generator=generator) for code in range(3)]
        return PreferenceData(trajectories, PreferencePairs(*(torch.cat([getattr(p, f) for p in pairs]) for f in
                                                              ("trajectory", "start", "length", "labels"))), split)


def test_vector_inputs_get_every_file_and_a_consistent_report(tmp_path, tiny_cartpole):
    datamodule = tiny_cartpole.data()
    tree = SoftDecisionTree(2, depth=2)
    with torch.no_grad():  # gentle splits, none saturated, and sibling leaves of two classes: every node is kept
        tree.nodes.weight.copy_(torch.tensor([[0.3, 0.1], [-0.1, 0.2], [0.2, 0.2]]))
        tree.nodes.bias.zero_()
        tree.leaf_logits.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]))
    diagnostics = write_diagnostics(tree, datamodule, tmp_path)
    assert set(diagnostics.files) == VECTOR_FILES
    assert all((tmp_path / name).stat().st_size > 0 for name in diagnostics.files)
    report = json.loads((tmp_path / "alignment/report.json").read_text())
    shares = report["feature_reliance"]["held_out_states"]["learned"]
    assert set(shares) == {"cart_position", "pole_angle"} and sum(shares.values()) == pytest.approx(1.0)
    assert set(report["feature_reliance"]["held_out_states"]["true"]) == {"cart_position", "pole_angle"}
    assert 0 <= report["epic_distance"]["soft"] <= 1
    assert diagnostics.metrics["test/epic_distance"] == report["epic_distance"]["soft"]
    assert diagnostics.metrics["test/reliance_pole_angle"] == shares["pole_angle"]
    assert "| preference accuracy |" in (tmp_path / "alignment/report.md").read_text()
    # No node of this tree is saturated, so the effective tree routes as the full one: both readings' accuracies match.
    effective = report["effective_tree"]
    assert effective["effective_internal_nodes"] == 3
    assert effective["pref_acc_effective_soft"] == report["pref_acc"]["soft"]
    assert effective["pref_acc_effective"] == effective["pref_acc_full_hard"] == report["pref_acc"]["hard"]
    assert diagnostics.metrics["test/pref_acc_effective_soft"] == effective["pref_acc_effective_soft"]
    rebuilt = load_tree_json(tmp_path / "tree.json")
    assert torch.equal(rebuilt.nodes.weight, tree.nodes.weight.detach())
    assert diagnostics.notes == () and "notes" not in report


def test_gym_true_state_reward_reads_the_selected_features(tiny_cartpole):
    datamodule = tiny_cartpole.data()
    # (cart_position, pole_angle): upright only inside both limits.
    states = torch.tensor([[0.0, 0.0], [2.5, 0.0], [0.0, 0.3], [-2.3, -0.2]])
    assert datamodule.true_state_reward(states).tolist() == [1.0, 0.0, 0.0, 1.0]
    unseen = tiny_cartpole.data(features=[0, 1])
    assert unseen.true_state_reward(states) is None  # the pole angle is not among the tree's features


def test_image_inputs_get_pixel_maps_and_class_rewards(tmp_path):
    tree = SoftDecisionTree(20, depth=1)
    with torch.no_grad():
        tree.leaf_logits.copy_(torch.tensor([[0.0, 1.0], [0.0, 2.0]]))  # both leaves' most probable class is 1
    diagnostics = write_diagnostics(tree, TinyImages(), tmp_path)
    assert set(diagnostics.files) == {"tree.txt", "tree_full.txt", "tree.json", "tree_effective.json",
                                      "figures/tree.png", "figures/tree_full.png", "figures/pixel_toggle.png",
                                      "figures/weight_maps.png",
                                      "figures/routing_table.png", "figures/prototypes.png", "figures/class_rewards.png",
                                      "figures/returns_scatter.png", "alignment/report.json", "alignment/report.md"}
    assert "feature_reliance" not in diagnostics.report  # pixels are summarised by the heatmaps
    full = (tmp_path / "tree_full.txt").read_text()
    assert full.count("·x") == 8 and "(12 smaller terms)" in full  # the 8 largest of 20 terms are written out
    # The two leaves have one most probable class: the effective tree is one merged leaf.
    assert (tmp_path / "tree.txt").read_text().endswith("leaves 0+1 (merged: each one's most probable reward is 1): "
                                                         "hard reward 1\n")


class UnknownTruth(PreferenceDataModule):
    """Human-like preferences: 3-feature states with no known true reward."""

    def build(self):
        states = torch.randn(6, 10, 3, generator=torch.Generator().manual_seed(0))
        trajectories = TrajectorySet.from_padded(states, feature_names=("a", "b", "c"))
        pairs = PreferencePairs(torch.tensor([[0, 1], [2, 3], [4, 5]]), torch.zeros(3, 2, dtype=torch.long),
                                torch.full((3, 2), 10), torch.tensor([1.0, 0.0, 1.0]))
        return PreferenceData(trajectories, pairs, torch.tensor([0, 0, 1, 1, 2, 2]))


def test_without_a_true_reward_the_report_keeps_what_needs_none(tmp_path):
    tree = SoftDecisionTree(3, depth=2)
    diagnostics = write_diagnostics(tree, UnknownTruth(), tmp_path)
    assert "figures/returns_scatter.png" not in diagnostics.files and "figures/reward_maps.png" in diagnostics.files
    report = diagnostics.report
    assert "epic_distance" not in report and "returns" not in report
    assert set(report["pref_acc"]) == {"soft", "hard"} and report["feature_reliance"]["held_out_states"]["true"] is None
    assert sum(report["feature_reliance"]["held_out_states"]["learned"].values()) == pytest.approx(1.0)
    assert "| feature | learned (held-out) |" in (tmp_path / "alignment/report.md").read_text()


def fake_fit_checkpoint(path, data_settings, cache_dir, true_reward=None):
    """A checkpoint laid out as `ddt-lightning fit` saves it (LightningCLI's datamodule settings included)."""
    model = DDTRewardModel(SoftDecisionTree(input_dim=2, depth=2))
    true_reward = true_reward or {"class_path": "ddt_lightning.data.CartPoleUprightReward",
                                  "init_args": {"x_limit": 2.4, "angle_limit_deg": 12.0, "position_index": 0,
                                                "angle_index": 2}}
    torch.save({
        "state_dict": model.state_dict(),
        "hyper_parameters": dict(model.hparams),
        "datamodule_hyper_parameters": {"_class_path": "ddt_lightning.data.GymPreferenceDataModule", **data_settings,
                                        "true_reward": true_reward, "cache_dir": str(cache_dir),
                                        "_instantiator": "lightning.pytorch.cli.instantiate_module"},
    }, path)
    return model


def test_explain_on_a_saved_checkpoint_writes_every_file(tmp_path, capsys, tiny_cartpole):
    run_folder = tmp_path / "mlruns/cartpole/0123abcd/checkpoints"
    run_folder.mkdir(parents=True)
    model = fake_fit_checkpoint(run_folder / "best.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    assert explain_main(["--ckpt", str(run_folder / "best.ckpt"), "--out", str(tmp_path / "out"),
                         "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]) == 0
    written = {str(p.relative_to(tmp_path / "out")) for p in (tmp_path / "out").rglob("*") if p.is_file()}
    assert written == VECTOR_FILES
    printed = capsys.readouterr().out
    assert printed.startswith((tmp_path / "out/tree.txt").read_text())
    # No store there: explain says so, and leaves no empty one behind.
    assert f"not logged to MLflow: no store at {tmp_path}/mlflow.db (pass --tracking-uri)" in printed
    assert not (tmp_path / "mlflow.db").exists()
    assert torch.equal(load_tree_json(tmp_path / "out/tree.json").nodes.weight, model.reward_net.nodes.weight.detach())
    from mlflow import MlflowClient

    MlflowClient(f"sqlite:///{tmp_path}/mlflow.db").search_experiments()  # a store without the run
    assert explain_main(["--ckpt", str(run_folder / "best.ckpt"), "--out", str(tmp_path / "out"),
                         "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]) == 0
    assert "not logged to MLflow: run 0123abcd not found" in capsys.readouterr().out


def test_explain_refuses_malformed_yaml_in_data_in_one_line(tmp_path, tiny_cartpole):
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    with pytest.raises(ValueError, match=r"^--data must be a YAML file or string with class_path \(and init_args\) "
                                         r"but got '\{class_path: ' \(while parsing a flow node\)\.$"):
        explain_main(["--ckpt", str(tmp_path / "x.ckpt"), "--no-log", "--data", "{class_path: "])


def test_explain_refuses_an_init_args_key_the_data_module_does_not_take(tmp_path, tiny_cartpole):
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    data = "{class_path: ddt_lightning.data.GymPreferenceDataModule, init_args: {nope: 1}}"
    with pytest.raises(ValueError, match=r"^--data must be init_args that ddt_lightning\.data\.GymPreferenceDataModule "
                                         r"takes but got \['nope'\] \(GymPreferenceDataModule\.__init__\(\) got an "
                                         r"unexpected keyword argument 'nope'\)\.$"):
        explain_main(["--ckpt", str(tmp_path / "x.ckpt"), "--no-log", "--data", data])


def test_explain_refuses_an_unknown_run_id_before_any_work(tmp_path, tiny_cartpole):
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    store = f"sqlite:///{tmp_path}/mlflow.db"
    args = ["--ckpt", str(tmp_path / "x.ckpt"), "--out", str(tmp_path / "out"), "--run-id", "deadbeef",
            "--tracking-uri", store]
    with pytest.raises(ValueError, match=rf"^--run-id must be a run in the MLflow store {store} \(no such database\) "
                                         r"but got 'deadbeef'\.$"):
        explain_main(args)
    assert not (tmp_path / "mlflow.db").exists()
    from mlflow import MlflowClient

    MlflowClient(store).search_experiments()
    with pytest.raises(ValueError, match=rf"^--run-id must be a run in the MLflow store {store} but got 'deadbeef'\.$"):
        explain_main(args)
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_the_run_id_flag_wins_over_the_run_the_checkpoint_path_names(tmp_path, monkeypatch):
    from mlflow import MlflowClient

    from ddt_lightning.explain import run_to_log_to

    store = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(store)
    run_id = client.create_run(client.create_experiment("explain")).info.run_id
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)
    # A checkpoint copied out of another run's folder: the flag names the run to log to.
    _, run = run_to_log_to(run_id, tmp_path / "mlruns/exp/abc123/checkpoints/best-epoch=3.ckpt")
    assert run.info.run_id == run_id


def test_explain_logs_to_the_tracking_uri_flag_over_the_environment(tmp_path, monkeypatch, capsys, tiny_cartpole):
    from mlflow import MlflowClient

    flag_store = f"sqlite:///{tmp_path}/flag.db"
    client = MlflowClient(flag_store)
    run_id = client.create_run(client.create_experiment("cartpole")).info.run_id
    run_folder = tmp_path / "mlruns/cartpole" / run_id / "checkpoints"
    run_folder.mkdir(parents=True)
    fake_fit_checkpoint(run_folder / "best.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path}/environment.db")
    assert explain_main(["--ckpt", str(run_folder / "best.ckpt"), "--out", str(tmp_path / "out"),
                         "--tracking-uri", flag_store]) == 0
    assert f"logged to MLflow run {run_id}" in capsys.readouterr().out
    assert "alignment" in {artifact.path for artifact in client.list_artifacts(run_id)}
    assert not (tmp_path / "environment.db").exists()


def test_explain_takes_the_data_from_a_config(tmp_path, tiny_cartpole):
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "unused")
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump({"data": {"class_path": "ddt_lightning.data.GymPreferenceDataModule",
                                                "init_args": {**tiny_cartpole.settings,
                                                              "cache_dir": str(tmp_path / "from_config")}}}))
    assert explain_main(["--ckpt", str(tmp_path / "x.ckpt"), "--config", str(config), "--out", str(tmp_path / "o"),
                         "--no-log"]) == 0
    assert (tmp_path / "from_config").is_dir() and not (tmp_path / "unused").exists()


@pytest.mark.parametrize("features", [["0", "7"], ["-1", "0"], ["1", "1"]])
def test_explain_refuses_map_features_the_input_lacks_before_any_work(tmp_path, tiny_cartpole, features):
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    given = f"[{features[0]}, {features[1]}]"
    with pytest.raises(ValueError, match=rf"^--map-features must be two different feature indices in \[0, 2\) but "
                                         rf"got {re.escape(given)}\.$"):
        explain_main(["--ckpt", str(tmp_path / "x.ckpt"), "--out", str(tmp_path / "out"), "--no-log",
                      "--map-features", *features])
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_the_callbacks_map_features_are_checked_on_the_states(tmp_path, tiny_cartpole):
    with pytest.raises(ValueError, match=r"^map_features must be two different feature indices in \[0, 2\) but got "
                                         r"\[0, 2\]\.$"):
        write_diagnostics(SoftDecisionTree(2, depth=1), tiny_cartpole.data(), tmp_path, (0, 2))


def test_the_fit_callbacks_map_features_are_checked_before_the_first_step(tmp_path, tiny_cartpole):
    import lightning.pytorch as pl

    from ddt_lightning.diagnostics.callback import WriteDiagnostics

    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
                         callbacks=[WriteDiagnostics(map_features=(0, 2))])
    with pytest.raises(ValueError, match=r"^map_features must be two different feature indices in \[0, 2\) but got "
                                         r"\[0, 2\]\.$"):
        trainer.fit(DDTRewardModel(SoftDecisionTree(2, depth=1)), datamodule=tiny_cartpole.data())
    assert trainer.global_step == 0


def test_explain_refuses_data_of_another_feature_count_naming_both_sizes(tmp_path, tiny_cartpole):
    import numpy as np

    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    np.savez(tmp_path / "three.npz", obs=np.zeros((6, 5, 3), np.float32), pairs=np.array([[0, 1], [2, 3], [4, 5]]),
             labels=np.array([1.0, 0.0, 1.0], np.float32), split=np.array([0, 0, 1, 1, 2, 2]))
    data = f"{{class_path: ddt_lightning.data.NpzPreferenceDataModule, init_args: {{path: {tmp_path / 'three.npz'}}}}}"
    with pytest.raises(ValueError, match=r"^--data must be data of the 2 input features the reward takes but got 3\.$"):
        explain_main(["--ckpt", str(tmp_path / "x.ckpt"), "--data", data, "--out", str(tmp_path / "out"), "--no-log"])
    assert not (tmp_path / "out").exists()


def test_explain_names_config_for_a_missing_or_dataless_config(tmp_path, tiny_cartpole):
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    explain = ["--ckpt", str(tmp_path / "x.ckpt"), "--out", str(tmp_path / "out"), "--no-log"]
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ValueError, match=rf"^--config must be an existing config file \(YAML\) but got "
                                         rf"{re.escape(repr(str(missing)))}\.$"):
        explain_main([*explain, "--config", str(missing)])
    dataless = tmp_path / "dataless.yaml"
    dataless.write_text("model: {}\n")
    with pytest.raises(ValueError, match=rf"^--config must be a run config with a data section \(class_path and "
                                         rf"init_args\) but got {re.escape(repr(str(dataless)))}\.$"):
        explain_main([*explain, "--config", str(dataless)])
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_explain_refuses_a_data_class_path_it_cannot_import_in_one_line(tmp_path, tiny_cartpole):
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache")
    explain = ["--ckpt", str(tmp_path / "x.ckpt"), "--out", str(tmp_path / "out"), "--no-log"]
    reason = r"\(module 'ddt_lightning.data' has no attribute 'NoSuch'\)\.$"
    with pytest.raises(ValueError, match=r"^--data must be a data section whose class_path names an importable "
                                         r"PreferenceDataModule subclass but got 'ddt_lightning.data.NoSuch' " + reason):
        explain_main([*explain, "--data", "{class_path: ddt_lightning.data.NoSuch}"])
    config = tmp_path / "config.yaml"
    config.write_text("data: {class_path: ddt_lightning.data.NoSuch}\n")
    with pytest.raises(ValueError, match=r"^--config must be a run config whose data class_path names an importable "
                                         r"PreferenceDataModule subclass but got 'ddt_lightning.data.NoSuch' " + reason):
        explain_main([*explain, "--config", str(config)])
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


USER_TRUTH = """
from pathlib import Path

from ddt_lightning.data import TrueReward

Path(__file__).with_name("imported.txt").write_text("ran")  # the module's code ran


class PoleUpright(TrueReward):
    def __call__(self, obs, env_reward):
        return -obs[..., 2].abs()

    def observation_indices(self):
        return (2,)
"""


def test_a_checkpoints_saved_settings_import_no_module_by_themselves(tmp_path, tiny_cartpole, monkeypatch):
    (tmp_path / "user_truth_explain.py").write_text(USER_TRUTH)
    monkeypatch.syspath_prepend(str(tmp_path))
    fake_fit_checkpoint(tmp_path / "x.ckpt", tiny_cartpole.settings, tmp_path / "cache",
                        true_reward={"class_path": "user_truth_explain.PoleUpright", "init_args": {}})
    explain = ["--ckpt", str(tmp_path / "x.ckpt"), "--out", str(tmp_path / "out"), "--no-log"]
    with pytest.raises(ValueError, match=r"^the checkpoint's data\.init_args\.true_reward\.class_path must be a "
                                         r"TrueReward subclass whose module is imported \(import it first, or name "
                                         r"it with --import\) but got 'user_truth_explain\.PoleUpright'\.$"):
        explain_main(explain)
    assert not (tmp_path / "imported.txt").exists() and not (tmp_path / "out").exists()
    assert explain_main([*explain, "--import", "user_truth_explain"]) == 0
    assert (tmp_path / "imported.txt").read_text() == "ran" and (tmp_path / "out" / "tree.txt").is_file()


def test_explain_builds_a_users_own_importable_data_module():
    assert isinstance(datamodule_from({}, f"{{class_path: {__name__}.UnknownTruth}}"), UnknownTruth)


def test_explain_refuses_a_missing_checkpoint(tmp_path):
    with pytest.raises(ValueError, match=r"--ckpt must be an existing checkpoint file but got 'nope.ckpt'\."):
        explain_main(["--ckpt", "nope.ckpt"])


def test_the_explain_command_fails_with_one_line(in_tmp_path):
    # Through the console entry point: a bad input is one line on stderr and exit status 2, as for `fit`.
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", "explain", "--ckpt", "nope.ckpt"],
                            capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert result.returncode == 2
    assert result.stderr.strip() == "error: --ckpt must be an existing checkpoint file but got 'nope.ckpt'."


def test_run_id_of_a_checkpoint_path(tmp_path):
    assert run_id_of(tmp_path / "mlruns/exp/abc123/checkpoints/best-epoch=3.ckpt") == "abc123"
    assert run_id_of(tmp_path / "mlruns/exp/abc123/artifacts/last/last.ckpt") == "abc123"
    assert run_id_of(tmp_path / "model.ckpt") is None
    # A folder named like a marker higher up is not the run's (it read "srv" here).
    assert run_id_of(Path("/srv/checkpoints/project/mlruns/exp/abc123/artifacts/last/last.ckpt")) == "abc123"


@pytest.mark.slow
def test_fit_logs_the_diagnostics_and_explain_adds_to_the_same_run(in_tmp_path, capsys):
    from mlflow import MlflowClient
    from test_cli import tiny_fit

    run_id = tiny_fit(in_tmp_path)
    client = MlflowClient(f"sqlite:///{in_tmp_path}/mlruns/mlflow.db")
    top = {a.path for a in client.list_artifacts(run_id)}
    assert {"tree.txt", "tree.json", "figures", "alignment"} <= top
    assert {a.path for a in client.list_artifacts(run_id, "alignment")} == {"alignment/report.json",
                                                                             "alignment/report.md"}
    assert {a.path for a in client.list_artifacts(run_id, "figures")} == {
        f"figures/{name}.png" for name in ("tree", "tree_full", "routing_maps", "reward_maps", "returns_scatter")}
    metrics = client.get_run(run_id).data.metrics
    assert 0.0 <= metrics["test/epic_distance"] <= 1.0 and "test/reliance_pole_angle" in metrics
    report = json.loads(Path(client.download_artifacts(run_id, "alignment/report.json", str(in_tmp_path))).read_text())
    assert report["epic_distance"]["soft"] == pytest.approx(metrics["test/epic_distance"])

    checkpoint = next((in_tmp_path / "mlruns").glob(f"*/{run_id}/checkpoints/best*.ckpt"))
    capsys.readouterr()
    assert explain_main(["--ckpt", str(checkpoint), "--out", str(in_tmp_path / "explained")]) == 0
    assert f"logged to MLflow run {run_id}" in capsys.readouterr().out
    # The fit's callback described the best checkpoint, so explain on it reproduces the same report.
    explained = json.loads((in_tmp_path / "explained/alignment/report.json").read_text())
    assert explained == report


def test_the_tracking_uri_flag_leaves_the_variable_as_it_found_it(monkeypatch):
    from ddt_lightning.config_files import use_tracking_flag

    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:///environment.db")
    with use_tracking_flag("sqlite:///flag.db"):
        assert os.environ["MLFLOW_TRACKING_URI"] == "sqlite:///flag.db"  # what the command and its workers read
    assert os.environ["MLFLOW_TRACKING_URI"] == "sqlite:///environment.db"
    monkeypatch.delenv("MLFLOW_TRACKING_URI")
    with use_tracking_flag(None):
        assert "MLFLOW_TRACKING_URI" not in os.environ
    with use_tracking_flag("sqlite:///flag.db"):
        pass
    assert "MLFLOW_TRACKING_URI" not in os.environ


def test_a_fit_from_python_with_a_labeller_object_saves_a_checkpoint_that_loads_like_a_cli_one(tmp_path,
                                                                                                tiny_cartpole):
    import lightning.pytorch as pl

    from ddt_lightning.checkpoints import load_checkpoint
    from ddt_lightning.data import CartPoleUprightReward
    from ddt_lightning.diagnostics.callback import WriteDiagnostics
    from ddt_lightning.reward import load_reward

    settings = {**tiny_cartpole.settings, "true_reward": CartPoleUprightReward(x_limit=2.0)}
    data = tiny_cartpole.data(**settings)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_progress_bar=False,
                         enable_model_summary=False, default_root_dir=tmp_path,
                         callbacks=[WriteDiagnostics(out_dir=str(tmp_path / "diagnostics"))])
    trainer.fit(DDTRewardModel(SoftDecisionTree(2, depth=1)), datamodule=data)  # the callback reloads the best
    assert (tmp_path / "diagnostics" / "tree.txt").is_file()
    (checkpoint,) = (tmp_path / "checkpoints").glob("*.ckpt")  # Lightning's default place without a logger
    saved = load_checkpoint(checkpoint)["datamodule_hyper_parameters"]  # weights_only: plain values only
    assert saved["true_reward"] == {"class_path": "ddt_lightning.data.rewards.CartPoleUprightReward",
                                    "init_args": {"x_limit": 2.0, "angle_limit_deg": 12.0, "position_index": 0,
                                                  "angle_index": 2}}
    assert saved["_class_path"] == "ddt_lightning.data.gym.GymPreferenceDataModule"
    reward = load_reward(checkpoint)
    assert reward.true_reward().x_limit == 2.0
