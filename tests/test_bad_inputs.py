"""Bad input, tried systematically: every public entry point answers with one clear line and exit status 2.

Each case runs the real console entry point (``ddt_lightning.entry.main``) in-process and checks the exit
status, that the message names the problem, and that no traceback reaches the user.
"""

import sys
from pathlib import Path

import lightning.pytorch  # noqa: F401  (its log handler keeps the sys.stderr of import time: import before capsys)
import numpy as np
import pytest
import torch
import yaml

from conftest import CARTPOLE, REPO, tiny_cli_args
from ddt_lightning.entry import main

# The parametrize table below is read at collection time, so it takes the tiny setup from conftest by name.
TINY = [*tiny_cli_args(max_epochs=1), "--trainer.logger", "false"]
DEPTH = "model.reward_net.init_args.depth"
SWEEP = str(REPO / "sweeps" / "cartpole.yaml")
GOOD_NPZ = dict(obs=np.zeros((4, 5, 2), np.float32), pairs=np.array([[0, 1], [2, 3]]),
                labels=np.array([1.0, 0.0], np.float32), split=np.array([0, 0, 1, 2]))


def write_files(folder: Path) -> None:
    """The bad files the cases below point at, all inside ``folder``."""
    (folder / "empty.yaml").write_text("")
    (folder / "unknown_key.yaml").write_text("model:\n  depht: 3\n")
    (folder / "wrong_type.yaml").write_text("model:\n  reward_net:\n    init_args:\n      depth: two\n")
    (folder / "malformed.yaml").write_text("model: [unclosed\n")
    (folder / "missing_data.yaml").write_text("model:\n  lr: 0.01\n")
    (folder / "empty.npz").write_bytes(b"")
    np.savez(folder / "good.npz", **GOOD_NPZ)
    (folder / "truncated.npz").write_bytes((folder / "good.npz").read_bytes()[:120])
    np.savez(folder / "rank.npz", **{**GOOD_NPZ, "obs": np.zeros((4, 5), np.float32)})
    np.savez(folder / "nan.npz", **{**GOOD_NPZ, "obs": np.full((4, 5, 2), np.inf, np.float32)})
    np.savez(folder / "labels.npz", **{**GOOD_NPZ, "labels": np.array([2.0, -1.0], np.float32)})
    np.savez(folder / "pair_ids.npz", **{**GOOD_NPZ, "pairs": np.array([[0, 9], [2, 3]])})
    np.savez(folder / "float_pairs.npz", **{**GOOD_NPZ, "pairs": np.array([[0.0, 1.0], [2.0, 3.0]])})
    np.savez(folder / "nolabels.npz", **{k: v for k, v in GOOD_NPZ.items() if k != "labels"})
    np.savez(folder / "pickled.npz", **{**GOOD_NPZ, "labels": np.array([1.0, 0.0], dtype=object)})
    np.savez(folder / "pairs_shape.npz", **{**GOOD_NPZ, "pairs": np.array([[0, 1, 2], [1, 2, 3]])})
    np.savez(folder / "split_shape.npz", **{**GOOD_NPZ, "split": np.array([0, 1, 2])})
    np.savez(folder / "split_codes.npz", **{**GOOD_NPZ, "split": np.array([0, 0, 3, 3])})
    np.savez(folder / "no_obs.npz", **{k: v for k, v in GOOD_NPZ.items() if k != "obs"})
    np.savez(folder / "bool_labels.npz", **{**GOOD_NPZ, "labels": np.array([True, False])})
    np.savez(folder / "past_end.npz", **{**GOOD_NPZ, "starts": np.array([[0, 4], [0, 0]]),
                                         "snippet_lengths": np.array([[2, 3], [2, 2]])})  # 4 + 3 > 5 steps
    (folder / "list.yaml").write_text("- soft\n- hard\n")
    torch.save({"state_dict": {"w": torch.ones(1)}}, folder / "good.ckpt")
    (folder / "corrupt.ckpt").write_bytes((folder / "good.ckpt").read_bytes()[:80])
    torch.save({"state_dict": {}, "code": Exploit()}, folder / "pickled.ckpt")
    (folder / "notes.txt").write_text("hello: not a checkpoint\n")
    torch.save({"state_dict": {"encoder.weight": torch.ones(3, 3)}, "pytorch-lightning_version": "1.0.0",
                "hyper_parameters": {"hidden_size": 7}}, folder / "other_model.ckpt")
    from ddt_lightning import DDTRewardModel, SoftDecisionTree

    four = DDTRewardModel(SoftDecisionTree(4, depth=1))  # a reward of 4 features, against the data's 2
    torch.save({"state_dict": four.state_dict(), "hyper_parameters": dict(four.hparams),
                "pytorch-lightning_version": "2.6.0"}, folder / "four_features.ckpt")
    two = DDTRewardModel(SoftDecisionTree(2, depth=1))  # a reward of the data's 2 features, with a stray setting
    torch.save({"state_dict": two.state_dict(), "hyper_parameters": {**two.hparams, "hidden_size": 7},
                "pytorch-lightning_version": "2.6.0"}, folder / "stray_setting.ckpt")
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 1)), folder / "reward.pt")  # what reward.export writes
    # The first release kept the tree's settings as the model's own hyperparameters, its weights under tree.*.
    torch.save({"state_dict": {"tree.nodes.weight": torch.ones(3, 2), "tree.nodes.bias": torch.zeros(3)},
                "hyper_parameters": {"input_dim": 2, "depth": 2, "num_classes": 2, "lr": 0.001}},
               folder / "first_release.ckpt")


def write_yaml_files(folder: Path, contents: dict[str, object]) -> None:
    """Write each of ``contents`` (file name -> content) into ``folder`` as YAML."""
    for name, content in contents.items():
        (folder / name).write_text(yaml.safe_dump(content))


def write_sweeps(folder: Path) -> None:
    """Sweep files that each break one rule of the sweep format."""
    good = {"base_configs": [CARTPOLE], "study_name": "bad", "n_trials": 1,
            "search_space": {DEPTH: {"type": "int", "low": 1, "high": 3}},
            "sampler": {"name": "tpe", "seed": 0, "n_startup_trials": 2, "multivariate": True, "constant_liar": True},
            "pruner": {"name": "none"}}
    variants = {
        "sweep_typo.yaml": {**good, "search_space": {"model.dpeth": {"type": "int", "low": 1, "high": 3}}},
        "sweep_range.yaml": {**good, "search_space": {DEPTH: {"type": "int", "low": 4, "high": 2}}},
        "sweep_sampler.yaml": {**good, "sampler": {"name": "annealing", "seed": 0}},
        "sweep_pruner.yaml": {**good, "pruner": {"name": "sometimes"}},
        "sweep_no_seed.yaml": {**good, "sampler": {"name": "random"}},
        "sweep_pruner_list.yaml": {**good, "pruner": ["median"]},
        "sweep_grace.yaml": {**good, "storage": {"heartbeat_interval": 60, "grace_period": 30}},
        "sweep_storage_key.yaml": {**good, "storage": {"heartbeat": 60}},
        "sweep_no_bases.yaml": {**good, "base_configs": []},
        "sweep_overrides_list.yaml": {**good, "overrides": [1, 2]},
        "sweep_overrides_searched.yaml": {**good, "overrides": {DEPTH: 2}},
        "sweep_study_name.yaml": {**good, "study_name": "my study/1"},
        "sweep_mlflow.yaml": {**good, "mlflow": {"experiment_name": "x", "uri": "y"}},
        "sweep_top_key.yaml": {**good, "n_trails": 3},
        "sweep_no_trials.yaml": {**good, "n_trials": 0},
        "sweep_param_type.yaml": {**good, "search_space": {DEPTH: {"type": "integer", "low": 1, "high": 3}}},
        "sweep_direction.yaml": {**good, "objective": {"direction": "max"}},
        "sweep_sampler_option.yaml": {**good, "sampler": {**good["sampler"], "n_startup": 3}},
        "sweep_no_logger.yaml": {**good, "base_configs": ["no_logger.yaml"]},
    }
    write_yaml_files(folder, variants)
    fit_config = yaml.safe_load(Path(CARTPOLE).read_text())
    write_yaml_files(folder, {"no_logger.yaml": {**fit_config, "trainer": {
        key: value for key, value in fit_config["trainer"].items() if key != "logger"}}})
    (folder / "sweep_empty.yaml").write_text("")


def write_policy_configs(folder: Path) -> None:
    """Policy configs that each break one rule of the policy config format."""
    ppo = yaml.safe_load((REPO / "configs" / "policy_cartpole.yaml").read_text())
    planning = yaml.safe_load((REPO / "configs" / "policy_mnist.yaml").read_text())
    variants = {
        "policy_lr_end.yaml": {**ppo, "ppo": {**ppo["ppo"], "learning_rate": {"schedule": "linear", "start": 1e-3,
                                                                               "end": 0.01}}},
        "policy_variants_text.yaml": {**ppo, "variants": "soft"},
        "policy_repeats.yaml": {**ppo, "variants": ["soft", "soft"]},
        "policy_eval_key.yaml": {**ppo, "eval": {"episodes": 20, "seeds": 3}},
        "policy_top_key.yaml": {**ppo, "seed": 3},
        "planning.yaml": planning,
        "planning_no_soft.yaml": {**planning, "variants": ["hard"]},
        "policy_no_variants.yaml": {**ppo, "variants": []},
    }
    write_yaml_files(folder, variants)


def write_online_configs(folder: Path) -> None:
    """Online configs that each break one rule of the online config format."""
    online = yaml.safe_load((REPO / "configs" / "online_cartpole.yaml").read_text())
    variants = {
        "online_no_data.yaml": {key: value for key, value in online.items() if key != "data"},
        "online_eval_key.yaml": {**online, "policy": {**online["policy"], "eval": {"episodes": 5, "seeds": 1}}},
        "online_std_bonus.yaml": {**online, "policy": {**online["policy"], "std_bonus": 0.5}},
        "online_top_key.yaml": {**online, "round": 3},
        "online_schedule.yaml": {**online, "labels": {**online["labels"], "schedule": "linear"}},
        "online_labels_key.yaml": {**online, "labels": {**online["labels"], "totl": 5}},
        "online_per_round.yaml": {**online, "labels": {"per_round": [10, 10]}},
    }
    write_yaml_files(folder, variants)


class Exploit:
    def __reduce__(self):
        return (print, ("this must never run",))


def fit(*extra: str) -> list[str]:
    return ["fit", "--config", CARTPOLE, *TINY, *extra]


def ckpt_test(checkpoint: str) -> list[str]:
    return ["test", "--config", CARTPOLE, *TINY, "--ckpt_path", checkpoint]


NPZ = ["--data", "ddt_lightning.data.NpzPreferenceDataModule", "--data.path"]
TREE = "--model.reward_net.init_args."

# (case id, argv, text the last line of stderr must contain)
CASES = [
    # CLI flags: wrong types, out-of-range values, unknown keys.
    ("flag-wrong-type", fit(TREE + "depth", "abc"), "Expected a <class 'int'>. Got value: abc"),
    ("flag-depth-zero", fit(TREE + "depth", "0"), "depth must be an integer >= 1 but got 0."),
    ("flag-lr-negative", fit("--model.lr", "-1"), "lr must be a finite number > 0 but got -1.0."),
    ("flag-weight-decay", fit("--model.weight_decay", "-0.1"), "weight_decay must be a number >= 0 but got -0.1."),
    ("flag-flip-rate", fit("--data.init_args.flip_rate", "1.0"), "flip_rate must be in [0, 1) but got 1.0."),
    ("flag-temperature", fit("--data.init_args.temperature", "-1"), "temperature must be a number >= 0 but got -1.0."),
    ("flag-pairs-zero", fit("--data.init_args.num_val_pairs", "0"), "num_val_pairs must be an integer >= 1 but got 0."),
    ("flag-two-trajectories", fit("--data.init_args.num_trajectories", "2"),
     "error: num_trajectories must be an integer >= 3 but got 2."),
    ("flag-val-fraction-one", fit("--data.init_args.val_fraction", "1.0"),
     "error: val_fraction must be in [0, 1) but got 1.0."),
    ("flag-no-features", fit("--data.init_args.features", "[]"),
     "error: features must be a non-empty list of observation indices but got []."),
    ("flag-eval-batch-zero", fit("--data.init_args.eval_batch_size", "0"),
     "error: eval_batch_size must be an integer >= 1 but got 0."),
    ("flag-unknown", fit("--model.nonexistent", "3"),
     "error: every argument must be one this command takes (--help lists them) but got --model.nonexistent 3."),
    ("flag-old-tree-key", fit("--model.depth", "3"),
     "error: every argument must be one this command takes (--help lists them) but got --model.depth 3; a reward "
     "net's own setting goes under --model.reward_net.init_args (--model.reward_net.init_args.depth)."),
    # A prefix of a flag is a typo, not that flag (argparse and jsonargparse 4 would expand it).
    ("flag-abbreviated", fit("--trainer.max_epoch=1"), "error: every argument must be one this command takes (--help lists them) but got --trainer.max_epoch=1."),
    ("explain-abbreviated", ["explain", "--ckp", "good.ckpt", "--no-log"],
     "error: --ckpt must be given but got none."),
    ("sweep-abbreviated", ["sweep", "--config", SWEEP, "--n-trial", "2"],
     "error: every argument must be one this command takes (--help lists them) but got --n-trial 2."),
    ("flag-data-key-typo", fit("--data.init_args.horizn", "5"),
     "error: Parser key \"data\": Problem with given class_path 'ddt_lightning.data.GymPreferenceDataModule': Option "
     "'horizn' is not accepted"),
    ("flag-nested-class-typo", fit("--data.init_args.true_reward.class_path", "ddt_lightning.data.CartPoleUprigthReward"),
     "error: Parser key \"data\": Problem with given class_path 'ddt_lightning.data.GymPreferenceDataModule': Parser "
     "key \"true_reward\": Problem with given class_path 'ddt_lightning.data.CartPoleUprigthReward': module "
     "'ddt_lightning.data' has no attribute 'CartPoleUprigthReward'"),
    ("flag-nested-key-typo", fit("--data.init_args.true_reward.init_args.angle_limt", "3"),
     "Problem with given class_path 'ddt_lightning.data.CartPoleUprightReward': Option 'angle_limt' is not accepted"),
    ("flag-reward-net-class", fit("--model.reward_net.class_path", "torch.nn.Linear"), "torch.nn.Linear"),
    ("flag-accelerator-absent", fit("--trainer.accelerator", "tpu"),
     "error: trainer.accelerator must be one this machine has (auto, cpu"),
    ("flag-strategy-unknown", fit("--trainer.strategy", "foo"),
     "error: trainer settings must be ones Lightning can run here but got ones it refuses (You selected an invalid "
     "strategy name: `strategy='foo'`. It must be either"),
    ("flag-num-nodes-zero", fit("--trainer.num_nodes", "0"), "error: trainer settings must be ones Lightning can run "
                                                             "here but got ones it refuses (`num_nodes` must be a "
                                                             "positive integer, but got 0)."),
    ("flag-labeller-of-another-env", fit("--data.init_args.env_id", "Pendulum-v1", "--data.init_args.features",
                                         "[0, 1, 2]"),
     "error: true_reward must be a labeller written for Pendulum-v1 (CartPoleUprightReward reads the observations of "
     "CartPole-v0, CartPole-v1, ddt_lightning/FixedHorizonCartPole-v0) but got CartPoleUprightReward("),
    ("flag-features-repeated", fit("--data.init_args.features", "[0, 0]"),
     "error: features must be different observation indices but got [0, 0]."),
    ("flag-input-dim-not-the-datas", fit(TREE + "input_dim", "7"),
     "error: model.reward_net.init_args.input_dim must be left out or the data's input_dim (2) but got 7."),
    ("flag-tracking-server-down", ["fit", "--config", CARTPOLE, *tiny_cli_args(max_epochs=1),
                                   "--trainer.logger.init_args.tracking_uri", "http://127.0.0.1:9"],
     "start the server or name another store (--trainer.logger.init_args.tracking_uri, or MLFLOW_TRACKING_URI)."),
    ("flag-tracking-scheme-unknown", ["fit", "--config", CARTPOLE, *tiny_cli_args(max_epochs=1),
                                      "--trainer.logger.init_args.tracking_uri", "foo://bar"],
     "error: tracking_uri must be a store URI that MLflow knows, such as sqlite:///mlruns/mlflow.db, postgresql://... "
     "or http://host:port, but got 'foo://bar'."),
    ("flag-cache-dir-a-file", fit("--data.init_args.cache_dir", "notes.txt"),
     "error: cache_dir must be a folder that can be created and written in but got 'notes.txt' (File exists)."),
    ("flag-horizon-zero", fit("--data.init_args.horizon", "0"), "error: horizon must be an integer >= 1 but got 0."),
    ("flag-snippet-length-zero", fit("--data.init_args.snippet_length", "0"),
     "error: snippet_length must be an integer >= 1 but got 0."),
    ("flag-test-fraction-one", fit("--data.init_args.test_fraction", "1.0"),
     "error: test_fraction must be in [0, 1) but got 1.0."),
    ("flag-fractions-leave-no-train-split", fit("--data.init_args.val_fraction", "0.6", "--data.init_args.test_fraction",
                                                 "0.5"),
     "error: test_fraction must be < 1 - val_fraction (0.4), so that the train split keeps trajectories, but got 0.5."),
    ("flag-env-without-box-observations", fit("--data.init_args.env_id", "FrozenLake-v1"),
     "error: env_id must be an env with a Box observation space but got 'FrozenLake-v1'."),
    ("flag-reward-values", fit(TREE + "reward_values", "[1.0]"),
     "reward_values must be a list of at least 2 numbers but got [1.0]."),
    ("flag-reward-range", fit(TREE + "reward_range", "[1.0]"),
     "error: reward_range must be a pair [r_min, r_max] but got [1.0]."),
    ("flag-feature-names", fit("--data.init_args.feature_names", "[a]"),
     "error: feature_names must be 2 names, one per feature but got ['a']."),
    # Config files: empty, unknown keys, wrong types, malformed YAML, missing keys, missing file.
    ("config-empty", ["fit", "--config", "empty.yaml"], "Unexpected config"),
    ("config-unknown-key", ["fit", "--config", CARTPOLE, "--config", "unknown_key.yaml", *TINY],
     "does not accept option 'model.depht'"),
    ("config-wrong-type", ["fit", "--config", CARTPOLE, "--config", "wrong_type.yaml", *TINY],
     "Expected a <class 'int'>. Got value: two"),
    ("config-malformed", ["fit", "--config", "malformed.yaml"], "line 2, column 1"),
    ("config-missing-key", ["fit", "--config", "missing_data.yaml"],
     "error: fit.model.reward_net, fit.data must be given but got none."),
    ("config-missing-file", ["fit", "--config", "nope.yaml"], "File does not exist"),
    # The .npz preference file.
    ("npz-empty", fit(*NPZ, "empty.npz"), "path must be a readable .npz preference file but got 'empty.npz'"),
    ("npz-truncated", fit(*NPZ, "truncated.npz"), "path must be a readable .npz preference file but got 'truncated.npz'"),
    ("npz-wrong-rank", fit(*NPZ, "rank.npz"), "obs must be an array [N, T, *state_shape] but got (4, 5)."),
    ("npz-inf", fit(*NPZ, "nan.npz"), "observations must be finite (no NaN or inf) but got 40 non-finite values."),
    ("npz-labels-range", fit(*NPZ, "labels.npz"),
     "error: labels must be in [0, 1] but got 2 that are not, the first [2.0, -1.0]."),
    ("npz-pair-ids-range", fit(*NPZ, "pair_ids.npz"),
     "error: pairs must be trajectory ids in [0, 4) but got 1 that are not, the first [9]."),
    ("npz-float-pairs", fit(*NPZ, "float_pairs.npz"), "error: pairs must be an integer array but got 'float64'."),
    ("npz-text-file", fit(*NPZ, "notes.txt"),
     "error: path must be a readable .npz preference file but got 'notes.txt' (not a zip archive, which an .npz file "
     "is)."),
    ("npz-missing-key", fit(*NPZ, "nolabels.npz"), "nolabels.npz must be an .npz file with a 'labels' array"),
    ("npz-pickled", fit(*NPZ, "pickled.npz"), "path must be a readable .npz preference file but got 'pickled.npz'"),
    ("npz-pairs-shape", fit(*NPZ, "pairs_shape.npz"), "error: pairs must be an array [M, 2] but got (2, 3)."),
    ("npz-split-shape", fit(*NPZ, "split_shape.npz"), "error: split must be an array [N] with N=4 but got (3,)."),
    ("npz-split-codes", fit(*NPZ, "split_codes.npz"),
     "error: split must be 0 (train), 1 (val) or 2 (test) but got [0, 3]."),
    ("npz-no-obs", fit(*NPZ, "no_obs.npz"),
     "error: no_obs.npz must be an .npz file with 'obs' (or 'states' and 'state_index') but got ['labels', 'pairs', "
     "'split']."),
    ("npz-bool-labels", fit(*NPZ, "bool_labels.npz"), "error: labels must be a numeric array but got 'bool'."),
    ("npz-snippet-past-the-end", fit(*NPZ, "past_end.npz"),
     "error: snippets must be inside their trajectory's length but got 'snippets running past the end'."),
    ("npz-missing-file", fit(*NPZ, "missing.npz"), "path must be an existing .npz file (a relative path is read "
                                                   "from the current folder, "),
    ("npz-missing-file-absolute", fit(*NPZ, "/nonexistent/missing.npz"),
     "error: path must be an existing .npz file but got '/nonexistent/missing.npz'."),
    # Checkpoints.
    ("ckpt-corrupt", ckpt_test("corrupt.ckpt"),
     "ckpt_path must be a readable checkpoint file but got 'corrupt.ckpt'"),
    ("ckpt-pickled-code", ckpt_test("pickled.ckpt"),
     "ckpt_path must be a checkpoint of tensors and plain containers"),
    ("ckpt-other-input-size", ckpt_test("four_features.ckpt"),
     "error: ckpt_path must be a checkpoint of a reward net for the data's 2 input features but got "
     "'four_features.ckpt' (its reward net takes 4)."),
    ("ckpt-unknown-hyperparameter", ckpt_test("stray_setting.ckpt"),
     "error: ckpt_path must be a checkpoint of a DDTRewardModel (unknown hyperparameters ['hidden_size']) but got "
     "'stray_setting.ckpt'."),
    ("ckpt-torchscript", ckpt_test("reward.pt"),
     "error: ckpt_path must be a training checkpoint (.ckpt) but got 'reward.pt', an exported TorchScript reward "
     "(torch.jit.load reads it)."),
    ("ckpt-other-model", ckpt_test("other_model.ckpt"),
     "ckpt_path must be a checkpoint with a model.reward_net (written by this version of ddt-lightning; refit it) "
     "but got 'other_model.ckpt'."),
    ("ckpt-first-release", ckpt_test("first_release.ckpt"),
     "ckpt_path must be a checkpoint with a model.reward_net (written by this version of ddt-lightning; refit it) "
     "but got 'first_release.ckpt'."),
    ("ckpt-missing", ckpt_test("missing.ckpt"),
     "ckpt_path must be an existing checkpoint file but got 'missing.ckpt'."),
    # The checkpoint given to explain.
    ("explain-corrupt", ["explain", "--ckpt", "corrupt.ckpt", "--no-log"],
     "--ckpt must be a readable checkpoint file but got 'corrupt.ckpt'"),
    ("explain-pickled-code", ["explain", "--ckpt", "pickled.ckpt", "--no-log"],
     "--ckpt must be a checkpoint of tensors and plain containers"),
    ("explain-other-model", ["explain", "--ckpt", "other_model.ckpt", "--no-log"],
     "--ckpt must be a checkpoint with a model.reward_net (written by this version of ddt-lightning; refit it) "
     "but got 'other_model.ckpt'."),
    ("explain-first-release", ["explain", "--ckpt", "first_release.ckpt", "--no-log"],
     "--ckpt must be a checkpoint with a model.reward_net (written by this version of ddt-lightning; refit it) "
     "but got 'first_release.ckpt'."),
    ("explain-missing", ["explain", "--ckpt", "missing.ckpt", "--no-log"],
     "--ckpt must be an existing checkpoint file but got 'missing.ckpt'."),
    ("explain-not-a-checkpoint", ["explain", "--ckpt", "notes.txt", "--no-log"],
     "error: --ckpt must be a checkpoint file written by torch.save but got 'notes.txt' (it is neither a zip archive "
     "nor a legacy torch pickle)."),
    ("policy-not-a-checkpoint", ["policy", "--config", str(REPO / "configs/policy_cartpole.yaml"), "--reward-ckpt",
                                 "notes.txt"],
     "error: --reward-ckpt must be a checkpoint file written by torch.save but got 'notes.txt' (it is neither a zip "
     "archive nor a legacy torch pickle)."),
    ("policy-tracking-scheme-unknown", ["policy", "--config", str(REPO / "configs/policy_cartpole.yaml"),
                                        "--reward-ckpt", "good.ckpt", "--tracking-uri", "foo://bar"],
     "error: tracking_uri must be a store URI that MLflow knows, such as sqlite:///mlruns/mlflow.db, postgresql://... "
     "or http://host:port, but got 'foo://bar'."),
    ("policy-import-missing", ["policy", "--config", str(REPO / "configs/policy_cartpole.yaml"), "--reward-ckpt",
                               "good.ckpt", "--import", "no_such_module_xyz"],
     "error: --import must be an importable module but got 'no_such_module_xyz' (No module named "
     "'no_such_module_xyz')."),
    ("distill-import-missing", ["distill", "--config", str(REPO / "configs/distill_cartpole.yaml"), "--teacher-ckpt",
                                "good.ckpt", "--import", "no_such_module_xyz"],
     "error: --import must be an importable module but got 'no_such_module_xyz' (No module named "
     "'no_such_module_xyz')."),
    # The policy config (checked before the reward is read).
    ("policy-lr-end-above-start", ["policy", "--config", "policy_lr_end.yaml", "--reward-ckpt", "good.ckpt"],
     "error: ppo.learning_rate.end must be a number in [0, start = 0.001] but got 0.01."),
    ("policy-variants-text", ["policy", "--config", "policy_variants_text.yaml", "--reward-ckpt", "good.ckpt"],
     "error: variants must be a list of variants but got 'soft'."),
    ("policy-variants-repeated", ["policy", "--config", "policy_repeats.yaml", "--reward-ckpt", "good.ckpt"],
     "error: variants must be a list without repeats but got ['soft', 'soft']."),
    ("policy-eval-key", ["policy", "--config", "policy_eval_key.yaml", "--reward-ckpt", "good.ckpt"],
     "error: eval must be a mapping with episodes and seed but got {'episodes': 20, 'seeds': 3}."),
    ("policy-top-key", ["policy", "--config", "policy_top_key.yaml", "--reward-ckpt", "good.ckpt"],
     "error: policy config key must be one of {'eval', 'horizon', 'method', 'ppo', 'seeds', 'start', 'timesteps', "
     "'tracking', 'variants', 'workers'} but got 'seed'."),
    ("planning-timesteps", ["policy", "--config", "planning.yaml", "--reward-ckpt", "good.ckpt", "--timesteps", "10"],
     "error: --timesteps must be left out with a planning config (it trains no policy) but got 10."),
    ("planning-without-soft", ["policy", "--config", "planning_no_soft.yaml", "--reward-ckpt", "good.ckpt"],
     "error: variants must be a list with soft (the plan is made on the soft reward) but got ['hard']."),
    ("policy-malformed-config", ["policy", "--config", "malformed.yaml", "--reward-ckpt", "good.ckpt"],
     "error: --config must be a readable YAML file but got 'malformed.yaml' (while parsing a flow sequence)."),
    ("policy-no-variants", ["policy", "--config", "policy_no_variants.yaml", "--reward-ckpt", "good.ckpt"],
     "error: variants must be a non-empty list but got []."),
    ("policy-mlp-ckpt-without-mlp-variant", ["policy", "--config", str(REPO / "configs/policy_cartpole.yaml"),
                                             "--reward-ckpt", "good.ckpt", "--mlp-ckpt", "good.ckpt"],
     "error: variants must be a list with mlp when --mlp-ckpt is given but got ['true', 'soft', 'hard']."),
    # The online config.
    ("online-config-not-a-mapping", ["online", "--config", "list.yaml"],
     "error: --config must be a YAML mapping of settings but got 'list.yaml'."),
    ("online-labels-schedule", ["online", "--config", "online_schedule.yaml"],
     "error: labels.schedule must be one of {'constant', 'hyperbolic', 'inverse_quadratic'} but got 'linear'."),
    ("online-labels-key", ["online", "--config", "online_labels_key.yaml"],
     "error: labels key must be one of {'initial_share', 'per_round', 'schedule', 'total'} but got 'totl'."),
    ("online-per-round-length", ["online", "--config", "online_per_round.yaml"],
     "error: labels.per_round must be one number or a list of 4 (one per round) but got [10, 10]."),
    ("online-labels-per-round-zero", ["online", "--config", str(REPO / "configs/online_cartpole.yaml"),
                                      "--labels-per-round", "0"],
     "error: --labels-per-round must be an integer >= 1 but got 0."),
    ("online-without-data", ["online", "--config", "online_no_data.yaml"],
     "error: data must be a {class_path, init_args} mapping of the data module (its training split is the first "
     "pool, its val and test splits the held-out pairs) but got None."),
    ("online-eval-key", ["online", "--config", "online_eval_key.yaml"],
     "error: policy.eval must be a mapping with episodes and seed but got {'episodes': 5, 'seeds': 1}."),
    ("online-std-bonus-without-ensemble", ["online", "--config", "online_std_bonus.yaml"],
     "error: policy.std_bonus must be 0 unless policy.reward is ensemble_mean but got 0.5."),
    ("online-top-key", ["online", "--config", "online_top_key.yaml"],
     "error: online config key must be one of {'candidate_factor', 'data', 'fit', 'labeller', 'labels', 'out_dir', "
     "'policy', 'reward_net', 'rounds', 'seed', 'selection', 'tracking'} but got 'round'."),
    # The sweep file.
    ("sweep-key-not-in-config", ["sweep", "--config", "sweep_typo.yaml"],
     "search_space key 'model.dpeth' must be a key of the base config"),
    ("sweep-empty-range", ["sweep", "--config", "sweep_range.yaml"], DEPTH),
    ("sweep-unknown-sampler", ["sweep", "--config", "sweep_sampler.yaml"], "annealing"),
    ("sweep-unknown-pruner", ["sweep", "--config", "sweep_pruner.yaml"], "sometimes"),
    ("sweep-empty-file", ["sweep", "--config", "sweep_empty.yaml"], "sweep_empty.yaml"),
    ("sweep-sampler-unseeded", ["sweep", "--config", "sweep_no_seed.yaml"],
     "error: sampler.seed must be set (an integer, for a reproducible study) but got None."),
    ("sweep-pruner-not-a-mapping", ["sweep", "--config", "sweep_pruner_list.yaml"],
     "error: pruner must be a mapping with a 'name' but got ['median']."),
    ("sweep-grace-period", ["sweep", "--config", "sweep_grace.yaml"],
     "error: storage.grace_period must be an integer > heartbeat_interval (60) but got 30."),
    ("sweep-storage-key", ["sweep", "--config", "sweep_storage_key.yaml"],
     "error: storage must be a mapping of url, heartbeat_interval, grace_period, max_retry but got ['heartbeat']."),
    ("sweep-no-base-configs", ["sweep", "--config", "sweep_no_bases.yaml"],
     "error: base_configs must be a non-empty list of fit config paths (relative to the sweep file) but got []."),
    ("sweep-overrides-not-a-mapping", ["sweep", "--config", "sweep_overrides_list.yaml"],
     "error: overrides must be a mapping of dotted config keys to values but got [1, 2]."),
    ("sweep-override-also-searched", ["sweep", "--config", "sweep_overrides_searched.yaml"],
     f"error: overrides must be keys that are not also searched but got [{DEPTH!r}]."),
    ("sweep-study-name", ["sweep", "--config", "sweep_study_name.yaml"],
     "error: study_name must be a name of letters, digits, '_', '.' or '-' but got 'my study/1'."),
    ("sweep-mlflow-key", ["sweep", "--config", "sweep_mlflow.yaml"],
     "error: mlflow must be a mapping with only 'experiment_name' but got {'experiment_name': 'x', 'uri': 'y'}."),
    ("sweep-top-key-typo", ["sweep", "--config", "sweep_top_key.yaml"],
     "error: the sweep file must be a mapping of keys among ['base_configs', 'mlflow', 'n_trials', 'objective', "
     "'objectives', 'overrides', 'pruner', 'sampler', 'search_space', 'storage', 'study_name', 'torch_threads'] but "
     "got ['n_trails']."),
    ("sweep-no-trials", ["sweep", "--config", "sweep_no_trials.yaml"],
     "error: n_trials must be an integer >= 1 but got 0."),
    ("sweep-missing-file", ["sweep", "--config", "nope_sweep.yaml"], "nope_sweep.yaml"),
    ("sweep-malformed", ["sweep", "--config", "malformed.yaml"],
     "error: --config must be valid YAML but got 'malformed.yaml' (ParserError)."),
    ("sweep-param-type", ["sweep", "--config", "sweep_param_type.yaml"],
     f"error: search_space[{DEPTH!r}].type must be one of {{'int', 'float', 'categorical'}} but got 'integer'."),
    ("sweep-direction", ["sweep", "--config", "sweep_direction.yaml"],
     "error: objective.direction must be one of {'maximize', 'minimize'} but got 'max'."),
    ("sweep-sampler-option", ["sweep", "--config", "sweep_sampler_option.yaml"],
     "error: sampler must be valid options of TPESampler but got {'constant_liar': True, 'multivariate': True, "
     "'n_startup': 3, 'n_startup_trials': 2, 'name': 'tpe', 'seed': 0} ("),  # then Python's TypeError, worded by it
    ("sweep-base-config-without-mlflow-logger", ["sweep", "--config", "sweep_no_logger.yaml"],
     "error: trainer.logger must be ddt_lightning.tracking.MLFlowLogger in the base config (trials log to MLflow) but "
     "got None."),
    ("sweep-no-workers", ["sweep", "--config", SWEEP, "--workers", "0"],
     "error: --workers must be an integer >= 1 but got 0."),
    ("sweep-zero-timeout", ["sweep", "--config", SWEEP, "--timeout", "0"],
     "error: --timeout must be a finite number > 0 but got 0.0."),
    # The labelling page's flags.
    ("label-no-store", ["label"], "error: --store must be given (or --online-run) but got None."),
    ("label-port", ["label", "--store", "s.sqlite", "--port", "70000"],
     "error: --port must be a port number in [0, 65535] (0: any free one) but got 70000."),
    ("label-pairs-without-config", ["label", "--store", "s.sqlite", "--pairs", "5"],
     "error: --config must be given with --pairs (the trajectories to draw them from) but got None."),
    ("label-zero-pairs", ["label", "--store", "zero.sqlite", "--config", CARTPOLE, "--pairs", "0"],
     "error: --pairs must be an integer >= 1 but got 0."),
    ("label-missing-store", ["label", "--store", "missing.sqlite"],
     "error: --store must be an existing store, or give --config and --pairs to make one but got 'missing.sqlite'."),
    ("label-missing-config", ["label", "--store", "new.sqlite", "--config", "nope.yaml", "--pairs", "5"],
     "error: --config must be an existing fit config file (YAML) but got 'nope.yaml'."),
    ("label-config-without-data", ["label", "--store", "new.sqlite", "--config", "missing_data.yaml", "--pairs", "5"],
     "error: --config must be a fit config with a data section (class_path and init_args) but got "
     "'missing_data.yaml'."),
    ("label-config-with-online-run", ["label", "--online-run", "abc", "--config", CARTPOLE],
     f"error: --config must be left out with --online-run (the run says what it labels) but got {CARTPOLE!r}."),
]


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad_inputs")
    write_files(folder)
    write_sweeps(folder)
    write_policy_configs(folder)
    write_online_configs(folder)
    return folder


@pytest.mark.parametrize(("argv", "expected"), [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_bad_input_gives_a_clear_error_and_exit_2(bad_files, monkeypatch, capsys, argv, expected):
    monkeypatch.chdir(bad_files)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", *argv])
    with pytest.raises(SystemExit) as exit_info:
        main()
    captured = capsys.readouterr()
    assert exit_info.value.code == 2
    assert "Traceback" not in captured.err
    assert "this must never run" not in captured.out + captured.err
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert lines and expected in lines[-1], captured.err[-1500:]
    assert "<class 'NoneType'>" not in lines[-1]  # a class_path section's typo is cut to the class's reason


@pytest.mark.parametrize("setting", [["--model.lr", "-1"], ["--model.weight_decay", "-0.1"],
                                     ["--model.balance_penalty", "-1"]], ids=["lr", "weight_decay", "balance_penalty"])
def test_a_setting_the_model_refuses_leaves_no_mlflow_store_behind(tmp_path, monkeypatch, capsys, setting):
    # jsonargparse builds trainer.logger before the model, and building the MLflow logger creates its store.
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    # TINY turns the logger off: these flags keep the config's MLflow logger.
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", "fit", "--config", CARTPOLE, *tiny_cli_args(max_epochs=1),
                                      *setting])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    assert f"{setting[0].removeprefix('--model.')} must be" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_the_table_covers_at_least_twenty_cases_across_the_entry_points():
    kinds = {case[0].split("-")[0] for case in CASES}
    assert len(CASES) >= 20 and {"flag", "config", "npz", "ckpt", "explain", "sweep"} <= kinds
