"""The public reward API: loading a reward, the two env wrappers, and the TorchScript export, on values checked here."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from mlflow import MlflowClient
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from conftest import free_port, tiny_data_settings
from ddt_lightning import MLPReward, SoftDecisionTree
from ddt_lightning.checks import ConfigError
from ddt_lightning.data import CartPoleUprightReward, GymPreferenceDataModule
from ddt_lightning.envs import FixedHorizonCartPole
from ddt_lightning.envs.policies import random_rollouts
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.reward import LearnedRewardVecEnvWrapper, LearnedRewardWrapper, export, load_reward
from ddt_lightning.reward_nets import RewardNet

FEATURES = [0, 2]  # cart position, pole angle
HORIZON = 7  # short episodes: a 16-step run truncates every env twice


def cartpole_data_settings(**overrides: object) -> dict:
    """The data settings as LightningCLI saves them in a checkpoint (``_class_path``, nested ``true_reward``)."""
    return {"_class_path": "ddt_lightning.data.GymPreferenceDataModule",
            **tiny_data_settings(cache_dir=None),
            "true_reward": {"class_path": "ddt_lightning.data.CartPoleUprightReward",
                            "init_args": {"x_limit": 2.4, "angle_limit_deg": 12.0}},
            "_instantiator": "lightning.pytorch.cli.instantiate_module", **overrides}


def sharp_tree() -> SoftDecisionTree:
    """A depth-2 tree over (x, theta) whose leaves hold classes 0, 1, 2, 1 (values 0, 0.5, 1, 0.5)."""
    tree = SoftDecisionTree(2, depth=2, num_classes=3)
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.tensor([[10.0, 0.0], [0.0, 40.0], [5.0, 40.0]]))
        tree.nodes.bias.copy_(torch.tensor([0.0, 0.5, -0.5]))
        tree.leaf_logits.copy_(4.0 * torch.eye(3)[[0, 1, 2, 1]])
    return tree


def save_reward_checkpoint(path: Path, net: RewardNet, data: dict | None = None, **extra: object) -> Path:
    """A checkpoint as ``ddt-lightning fit`` writes one: the module's weights and hparams, and the data settings."""
    model = DDTRewardModel(net)
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams),
                "datamodule_hyper_parameters": cartpole_data_settings() if data is None else data, **extra}, path)
    return path


@pytest.fixture
def tree_reward(tmp_path):
    """The sharp tree, saved and loaded back, and the tree itself."""
    tree = sharp_tree()
    return load_reward(save_reward_checkpoint(tmp_path / "tree.ckpt", tree)), tree


def tree_reward_of(tree: SoftDecisionTree, states: np.ndarray, hard: bool) -> np.ndarray:
    """The tree's reward of raw CartPole states, features picked here by hand."""
    with torch.no_grad():
        features = torch.from_numpy(np.asarray(states, dtype=np.float32)[:, FEATURES])
        return (tree.hard_reward(features) if hard else tree(features)).numpy()


def fixed_horizon_env() -> gym.Env:
    return FixedHorizonCartPole(horizon=HORIZON)


def seeded_actions(steps: int, num_envs: int) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 2, size=(steps, num_envs))


@pytest.mark.parametrize("hard", [False, True])
def test_the_vecenv_reward_is_the_trees_reward_of_the_state_acted_in_across_auto_resets(tree_reward, hard):
    reward, tree = tree_reward
    venv = DummyVecEnv([fixed_horizon_env] * 3)
    venv.seed(10)
    wrapped = LearnedRewardVecEnvWrapper(venv, reward, hard=hard)
    observations = wrapped.reset()
    scored, returned, terminal = [], [], []
    for actions in seeded_actions(16, 3):
        acted_in = observations
        observations, rewards, dones, infos = wrapped.step(actions)
        assert rewards.dtype == np.float32 and rewards.shape == (3,)
        np.testing.assert_array_equal(rewards, tree_reward_of(tree, acted_in, hard))
        # The env's own reward is kept: the upright labeller's on the same states.
        upright = CartPoleUprightReward()(torch.from_numpy(acted_in), torch.zeros(3)).numpy()
        np.testing.assert_array_equal([info["env_reward"] for info in infos], upright)
        for i in np.flatnonzero(dones):
            # After an auto-reset, the next scored state is the reset observation, not the terminal one.
            terminal.append(infos[i]["terminal_observation"])
            assert not np.array_equal(infos[i]["terminal_observation"], observations[i])
        scored.append(acted_in)
        returned.append(rewards)
    assert len(terminal) == 6  # every env truncated after steps 7 and 14
    # The check has teeth: the rewards vary, and scoring the terminal states instead of the reset states (the ones
    # acted in at step 8) would have given other rewards.
    assert len(np.unique(np.concatenate(returned))) > 1
    assert not np.array_equal(tree_reward_of(tree, np.array(terminal[:3]), hard),
                              tree_reward_of(tree, scored[HORIZON], hard))


class SharedBufferVecEnv(VecEnvWrapper):
    """Hands out one observation buffer that every reset and step overwrites in place, as some VecEnvs do."""

    def reset(self):
        self.buffer = self.venv.reset().copy()
        return self.buffer

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        self.buffer[:] = observations
        return self.buffer, rewards, dones, infos


def test_the_vecenv_wrapper_scores_the_state_acted_in_when_the_venv_overwrites_its_observation_buffer(tree_reward):
    reward, tree = tree_reward
    venv = LearnedRewardVecEnvWrapper(SharedBufferVecEnv(DummyVecEnv([fixed_horizon_env] * 2)), reward)
    venv.seed(3)
    observations = venv.reset()
    returned, acted_in = [], []
    for step_actions in seeded_actions(6, 2):
        acted_in.append(observations.copy())
        returned.append(venv.step(step_actions)[1])
    expected = np.array([tree_reward_of(tree, states, False) for states in acted_in])
    np.testing.assert_array_equal(returned, expected)
    # The check has teeth: scoring the state reached (what the overwritten buffer holds) gives other rewards.
    reached = np.array([tree_reward_of(tree, states, False) for states in [*acted_in[1:], observations]])
    assert not np.array_equal(expected, reached)


def test_the_gymnasium_wrapper_scores_the_state_acted_in_when_the_caller_overwrites_the_observation(tree_reward):
    reward, tree = tree_reward
    env = LearnedRewardWrapper(fixed_horizon_env(), reward)
    observation, _ = env.reset(seed=3)
    scribbled = np.full(4, -3.0, dtype=np.float32)  # what an outer wrapper normalising in place might leave
    assert tree_reward_of(tree, scribbled[None], False)[0] != tree_reward_of(tree, observation[None], False)[0]
    for action in (0, 1, 1):
        acted_in = observation.copy()
        observation[:] = scribbled
        observation, value, *_ = env.step(action)
        assert value == tree_reward_of(tree, acted_in[None], False)[0]


@pytest.mark.parametrize("hard", [False, True])
def test_the_gymnasium_wrapper_gives_the_vecenv_wrappers_rewards(tree_reward, hard):
    reward, _ = tree_reward
    actions = seeded_actions(16, 3)
    venv = LearnedRewardVecEnvWrapper(DummyVecEnv([fixed_horizon_env] * 3), reward, hard=hard)
    venv.seed(10)
    venv.reset()
    vector_rewards = np.array([venv.step(step_actions)[1] for step_actions in actions])
    for i in range(3):
        env = LearnedRewardWrapper(fixed_horizon_env(), reward, hard=hard)
        env.reset(seed=10 + i)
        rewards = []
        for action in actions[:, i]:
            _, value, _, truncated, info = env.step(action)
            rewards.append(value)
            if truncated:
                env.reset()  # as DummyVecEnv auto-resets: unseeded, the env's generator continuing
        np.testing.assert_allclose(rewards, vector_rewards[:, i], rtol=0, atol=0)


def test_each_env_of_the_vecenv_keeps_its_own_env_reward_in_info(tree_reward):
    reward, _ = tree_reward

    def paying(amount: float):
        # An env whose own reward is `amount` every step, so that each env's info can be told apart.
        return lambda: gym.wrappers.TransformReward(fixed_horizon_env(), lambda _: amount)

    wrapped = LearnedRewardVecEnvWrapper(DummyVecEnv([paying(0.5), paying(2.0), paying(-1.0)]), reward)
    wrapped.reset()
    _, _, _, infos = wrapped.step(np.array([0, 1, 0]))
    assert [info["env_reward"] for info in infos] == [0.5, 2.0, -1.0]


def test_the_gymnasium_wrapper_keeps_the_env_reward_in_info(tree_reward):
    reward, tree = tree_reward
    env = LearnedRewardWrapper(fixed_horizon_env(), reward)
    observation, _ = env.reset(seed=0)
    _, value, _, _, info = env.step(1)
    assert info["env_reward"] == 1.0  # gymnasium's start is inside the limits
    assert value == pytest.approx(float(tree_reward_of(tree, observation[None], False)[0]), abs=0)


def test_random_rollouts_reset_and_act_in_trajectory_n_with_seed_plus_n():
    observations, rewards = random_rollouts("CartPole-v1", 2, 8, seed=5)
    for n in range(2):
        env = gym.make("CartPole-v1")
        observation, _ = env.reset(seed=5 + n)
        env.action_space.seed(5 + n)
        expected = [observation]
        for _ in range(7):
            expected.append(env.step(env.action_space.sample())[0])
        np.testing.assert_array_equal(observations[n].numpy(), np.array(expected))
    np.testing.assert_array_equal(rewards.numpy(), np.ones((2, 8)))  # CartPole-v1 pays 1 a step


def test_features_are_what_the_gym_data_made_of_the_env_observations(tiny_cartpole):
    data = tiny_cartpole.data()
    data.setup("fit")
    settings = tiny_cartpole.settings
    observations, _ = random_rollouts("CartPole-v1", settings["num_trajectories"], settings["horizon"], seed=0)
    expected = data.trajectories.states[data.trajectories.state_index]
    torch.testing.assert_close(data.observation_features(observations), expected, rtol=0, atol=0)
    torch.testing.assert_close(data.observation_features(observations.double().numpy()), expected, rtol=0, atol=0)


def test_the_reward_rebuilds_its_data_and_labeller_from_the_checkpoint(tree_reward):
    reward, _ = tree_reward
    assert reward.env_id == "CartPole-v1" and reward.observation_shape == (4,)
    data = reward.data_module()
    assert isinstance(data, GymPreferenceDataModule) and data.features == FEATURES and data.horizon == 30
    assert data is not reward.data_module()  # a fresh one each time
    assert repr(reward.true_reward()) == repr(CartPoleUprightReward())
    states = np.array([[0.1, 0.0, -0.05, 0.0], [2.0, 1.0, 0.3, 0.0]], dtype=np.float32)
    torch.testing.assert_close(reward.features(states), torch.from_numpy(states[:, FEATURES]), rtol=0, atol=0)


TORCH_ONLY = """
import sys, torch
states = torch.load(sys.argv[1])
outputs = {name: torch.jit.load(path)(states[name]) for name, path in zip(("soft", "hard", "float64"), sys.argv[3:])}
outputs["imported"] = sorted(name for name in sys.modules if name.split(".")[0] in ("ddt_lightning", "lightning",
                                                                                      "gymnasium", "mlflow"))
torch.save(outputs, sys.argv[2])
"""


def test_the_exported_file_loads_with_torch_alone_and_gives_the_nets_rewards(tree_reward, tmp_path):
    reward, tree = tree_reward
    # CartPole states inside the limits and out of them.
    states = (np.random.default_rng(0).normal(size=(50, 4)) * [1.5, 1.0, 0.2, 1.0]).astype(np.float32)
    soft, hard = export(reward, tmp_path / "soft.pt"), export(reward, tmp_path / "hard.pt", hard=True)
    torch.save({"soft": torch.from_numpy(states), "hard": torch.from_numpy(states),
                "float64": torch.from_numpy(states).double()}, tmp_path / "states.pt")
    # Outside the repository and without PYTHONPATH, so that only the file and torch are at hand.
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    subprocess.run([sys.executable, "-c", TORCH_ONLY, str(tmp_path / "states.pt"), str(tmp_path / "out.pt"),
                    str(soft), str(hard), str(soft)], check=True, cwd=tmp_path, env=environment,
                   capture_output=True)
    outputs = torch.load(tmp_path / "out.pt")
    assert outputs["imported"] == []
    expected_soft, expected_hard = tree_reward_of(tree, states, False), tree_reward_of(tree, states, True)
    assert len(np.unique(expected_hard)) > 1
    np.testing.assert_allclose(outputs["soft"].numpy(), expected_soft, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(outputs["hard"].numpy(), expected_hard)
    # Observations of another dtype are converted as the data converted them.
    np.testing.assert_allclose(outputs["float64"].numpy(), expected_soft, rtol=0, atol=1e-6)


def test_an_exported_mnist_reward_normalises_the_images_as_the_data_did(tmp_path, mnist_images):
    root, written = mnist_images
    torch.manual_seed(0)
    tree = SoftDecisionTree(784, depth=2)
    data = {"_class_path": "ddt_lightning.data.MNISTPreferenceDataModule", "root": str(root), "download": False,
            "digits": [0, 1, 2], "num_train_trajectories": 4, "num_val_trajectories": 2, "num_test_trajectories": 2,
            "snippet_length": 3, "num_train_pairs": 10, "num_val_pairs": 4, "num_test_pairs": 4, "max_steps": 10}
    reward = load_reward(save_reward_checkpoint(tmp_path / "mnist.ckpt", tree, data))
    assert reward.env_id is None and reward.observation_shape == (1, 28, 28)
    module = reward.data_module()
    module.setup("fit")
    # The raw uint8 image of every state, from the files written: MNIST train for splits 0 and 1, test for 2.
    files = {0: written["train"][0], 1: written["train"][0], 2: written["t10k"][0]}
    images = np.stack([files[int(split)][int(source)]
                       for split, source in zip(module.image_split, module.image_source)])[:, None]
    features = reward.features(images)
    torch.testing.assert_close(features, module.trajectories.states.flatten(1), rtol=0, atol=0)
    with pytest.warns(FutureWarning, match=r"`torch\.jit\.load` is deprecated"):
        exported = torch.jit.load(str(export(reward, tmp_path / "mnist.pt")))
    with torch.no_grad():
        torch.testing.assert_close(exported(torch.from_numpy(images)), tree(features), rtol=0, atol=1e-6)


@pytest.fixture(scope="module")
def mnist_images(tmp_path_factory):
    from test_mnist import write_raw_mnist

    root = tmp_path_factory.mktemp("mnist")
    return root, write_raw_mnist(root, {"train": 40, "t10k": 20}, num_digits=3, shuffle=False)


def log_checkpoint(client: MlflowClient, run_id: str, path: Path, score: float | None, tmp_path: Path,
                   mode: str = "max") -> None:
    """Log a checkpoint as Lightning's MLFlowLogger does: a folder of its name with the file and its metadata."""
    folder = tmp_path / "logged" / path.stem
    folder.mkdir(parents=True)
    (folder / path.name).write_bytes(path.read_bytes())
    (folder / "metadata.yaml").write_text(yaml.safe_dump({"score": score, "Checkpoint": {"mode": mode}}))
    client.log_artifacts(run_id, str(folder), path.stem)


@pytest.fixture(scope="module")
def sqlite_store(tmp_path_factory):
    """A tmp SQLite store (made once: a new store takes seconds) with one experiment: its folder, URI and client."""
    root = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{root}/mlruns/mlflow.db"
    (root / "mlruns").mkdir()
    client = MlflowClient(uri)
    experiment = client.create_experiment("cartpole", artifact_location=(root / "artifacts").as_uri())
    return root, uri, client, experiment


@pytest.fixture
def store(sqlite_store):
    """The store's URI and client, and a new run in it."""
    _, uri, client, experiment = sqlite_store
    return uri, client, client.create_run(experiment).info.run_id


def test_a_run_id_gives_the_best_logged_checkpoint_or_the_last(store, tmp_path, monkeypatch):
    uri, client, run_id = store
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the downloads go
    trees = [sharp_tree(), SoftDecisionTree(2, depth=2), SoftDecisionTree(2, depth=2)]
    for name, tree, score in (("best-epoch=1", trees[0], 0.9), ("best-epoch=0", trees[1], 0.7),
                              ("last", trees[2], 0.8)):
        log_checkpoint(client, run_id, save_reward_checkpoint(tmp_path / f"{name}.ckpt", tree), score, tmp_path)
    states = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    best, last = load_reward(run_id, uri), load_reward(run_id, uri, which="last")
    assert best.run_id == run_id and Path(best.source).name == "best-epoch=1.ckpt"
    # A second load reuses the run's download folder rather than making another copy.
    assert load_reward(run_id, uri).source == best.source and f"ddt_lightning-reward-{run_id}-best" in best.source
    np.testing.assert_array_equal(best(states).numpy(), tree_reward_of(trees[0], states, False))
    np.testing.assert_array_equal(last(states).numpy(), tree_reward_of(trees[2], states, False))


def test_a_run_id_whose_callback_minimised_gives_the_lowest_scored_checkpoint(store, tmp_path, monkeypatch):
    uri, client, run_id = store
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    for epoch, score in ((0, 0.5), (1, 0.3), (2, 0.4)):  # monitor val/loss, mode min: epoch 1 is the best
        path = save_reward_checkpoint(tmp_path / f"best-epoch={epoch}.ckpt", SoftDecisionTree(2, depth=1))
        log_checkpoint(client, run_id, path, score, tmp_path, mode="min")
    assert Path(load_reward(run_id, uri).source).name == "best-epoch=1.ckpt"


def test_a_run_id_with_several_best_checkpoints_and_no_scores_fails_in_one_line(store, tmp_path):
    uri, client, run_id = store
    for epoch in (0, 1):
        path = save_reward_checkpoint(tmp_path / f"best-epoch={epoch}.ckpt", SoftDecisionTree(2, depth=1))
        log_checkpoint(client, run_id, path, None, tmp_path)
    with pytest.raises(ConfigError, match=rf"^source must be a run whose best-\* checkpoints have logged scores "
                                          rf"\(metadata\.yaml\) to rank them by but got '{run_id} \(2 best-\* "
                                          rf"checkpoints, none scored\)'\.$"):
        load_reward(run_id, uri)


def test_a_run_id_reads_the_local_checkpoint_first(sqlite_store, store, tmp_path):
    uri, client, run_id = store
    log_checkpoint(client, run_id, save_reward_checkpoint(tmp_path / "best-epoch=0.ckpt", sharp_tree()), 0.5,
                   tmp_path)
    # Where `ddt-lightning fit` keeps a run's checkpoints: <store folder>/<experiment>/<run id>/checkpoints.
    local = sqlite_store[0] / "mlruns" / "cartpole" / run_id / "checkpoints"
    local.mkdir(parents=True)
    save_reward_checkpoint(local / "best-epoch=2.ckpt", SoftDecisionTree(2, depth=2))
    reward = load_reward(run_id, uri)
    assert Path(reward.source) == local / "best-epoch=2.ckpt" and reward.run_id == run_id



def test_a_run_id_with_several_local_best_checkpoints_gives_the_one_its_callback_ranked_best(sqlite_store, store):
    uri, _, run_id = store  # nothing logged as artifacts: log_model false, save_top_k 3
    local = sqlite_store[0] / "mlruns" / "cartpole" / run_id / "checkpoints"
    local.mkdir(parents=True)
    # As Lightning saves them: each top-k checkpoint holds the callback's state as of its save. The newest (epoch 2)
    # ranks epoch 1 best, which is neither the first file by name nor the newest.
    for epoch, best in ((0, 0), (1, 1), (2, 1)):
        state = {"monitor": "val/pref_acc", "best_model_path": str(local / f"best-epoch={best}.ckpt"),
                 "current_score": torch.tensor(0.5 + 0.1 * epoch - 0.3 * (epoch == 2))}
        # A second ModelCheckpoint (every n steps, no monitor) names its own newest file as its "best".
        steps = {"monitor": None, "best_model_path": str(local / f"step-{10 * (epoch + 1)}.ckpt")}
        save_reward_checkpoint(local / f"best-epoch={epoch}.ckpt", SoftDecisionTree(2, depth=1), epoch=epoch,
                               global_step=10 * (epoch + 1),
                               callbacks={"ModelCheckpoint{'every_n_train_steps': 10}": steps,
                                          "ModelCheckpoint{'monitor': 'val/pref_acc', 'mode': 'max'}": state})
    (local / "best-epoch=3.ckpt").write_bytes((local / "best-epoch=2.ckpt").read_bytes()[:100])  # being written
    assert Path(load_reward(run_id, uri).source) == local / "best-epoch=1.ckpt"

def test_a_store_given_to_load_reward_wins_over_mlflow_tracking_uri(sqlite_store, store, tmp_path, monkeypatch):
    uri, client, run_id = store
    local = sqlite_store[0] / "mlruns" / "cartpole" / run_id / "checkpoints"
    local.mkdir(parents=True)
    save_reward_checkpoint(local / "best-epoch=2.ckpt", sharp_tree())
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path}/elsewhere/mlflow.db")  # holds no such run
    reward = load_reward(run_id, uri)  # it looked in the variable's store, and refused the run as unknown
    assert Path(reward.source) == local / "best-epoch=2.ckpt"
    assert os.environ["MLFLOW_TRACKING_URI"] == f"sqlite:///{tmp_path}/elsewhere/mlflow.db"  # put back


def test_an_unknown_run_id_fails_in_one_line(store):
    uri, _, _ = store
    with pytest.raises(ConfigError, match=rf"^--reward-run must be a \.ckpt file or the id of a run in the MLflow "
                                          rf"store {uri} but got '0123456789abcdef0123456789abcdef'\.$"):
        load_reward("0123456789abcdef0123456789abcdef", uri, arg="--reward-run")


def test_a_run_without_a_checkpoint_fails_in_one_line(sqlite_store, store):
    uri, _, run_id = store
    local = sqlite_store[0] / "mlruns" / "cartpole" / run_id / "checkpoints"
    with pytest.raises(ConfigError, match=rf"^source must be a run with a best-\*\.ckpt checkpoint \(in {local} or "
                                          rf"among its artifacts\) but got '{run_id}'\.$"):
        load_reward(run_id, uri)


def test_a_run_id_in_a_store_that_is_not_there_fails_without_making_one(tmp_path):
    uri = f"sqlite:///{tmp_path}/none/mlflow.db"
    with pytest.raises(ConfigError, match=r"^source must be a \.ckpt file or the id of a run in the MLflow store "
                                          r".* \(no such database\) but got 'abc'\.$"):
        load_reward("abc", uri)
    assert not (tmp_path / "none").exists()


def test_a_run_id_on_a_tracking_server_that_is_down_fails_at_once_naming_the_server():
    uri = f"http://127.0.0.1:{free_port()}"  # a port nothing listens on
    with pytest.raises(ConfigError, match=rf"^tracking_uri must be a reachable MLflow tracking server but got "
                                          rf"'{uri}' \(.*\); start the server or name another store \(tracking_uri, "
                                          r"or MLFLOW_TRACKING_URI\)\.$"):
        load_reward("0123456789abcdef0123456789abcdef", uri)


def test_a_checkpoint_path_in_a_run_folder_names_the_run(tmp_path):
    run_id = "0123456789abcdef0123456789abcdef"
    folder = tmp_path / "cartpole" / run_id / "checkpoints"
    folder.mkdir(parents=True)
    assert load_reward(save_reward_checkpoint(folder / "last.ckpt", sharp_tree())).run_id == run_id
    assert load_reward(save_reward_checkpoint(tmp_path / "x.ckpt", sharp_tree())).run_id is None


def test_a_checkpoint_that_is_not_a_reward_model_fails_in_one_line(tmp_path):
    torch.save({"weight": torch.zeros(2)}, tmp_path / "tensors.ckpt")
    with pytest.raises(ConfigError, match=r"^source must be a Lightning checkpoint \(a dict with a 'state_dict'\) "
                                          r"but got '.*tensors\.ckpt'\.$"):
        load_reward(tmp_path / "tensors.ckpt")
    torch.save({"state_dict": {"layer.weight": torch.zeros(2)}, "hyper_parameters": {"hidden": 8}},
               tmp_path / "other.ckpt")
    with pytest.raises(ConfigError, match=r"^source must be a checkpoint of a reward model \(a DDTRewardModel, as "
                                          r"`ddt-lightning fit` writes\) but got '.*other\.ckpt'\.$"):
        load_reward(tmp_path / "other.ckpt")
    # A checkpoint whose model took a setting DDTRewardModel does not take is another model's.
    stray = torch.load(save_reward_checkpoint(tmp_path / "stray.ckpt", sharp_tree()), weights_only=True)
    stray["hyper_parameters"]["hidden_size"] = 7
    torch.save(stray, tmp_path / "stray.ckpt")
    with pytest.raises(ConfigError, match=r"^source must be a checkpoint of a reward model \(a DDTRewardModel, as "
                                          r"`ddt-lightning fit` writes\) but got '.*stray\.ckpt'\.$"):
        load_reward(tmp_path / "stray.ckpt")
    # A reward model saved without the data's settings (not by the CLI) cannot say which observations it reads.
    path = save_reward_checkpoint(tmp_path / "no_data.ckpt", sharp_tree(), data={"horizon": 30})
    with pytest.raises(ConfigError, match=r"^source must be a checkpoint with the settings of the data it was fit "
                                          r"on \(as `ddt-lightning fit` saves them\) but got '.*no_data\.ckpt'\.$"):
        load_reward(path)


@pytest.mark.parametrize(("settings", "message"), [
    ({"_class_path": "subprocess.Popen"},
     r"the reward's data\.class_path must be a PreferenceDataModule subclass but got 'subprocess\.Popen' \(a class, "
     r"not a PreferenceDataModule subclass\)\."),
    ({"true_reward": {"class_path": "builtins.eval", "init_args": {}}},
     r"the reward's data\.init_args\.true_reward\.class_path must be a TrueReward subclass but got 'builtins\.eval' "
     r"\(an object of type builtin_function_or_method, not a class\)\."),
])
def test_data_settings_build_only_the_packages_classes(tmp_path, settings, message):
    path = save_reward_checkpoint(tmp_path / "bad.ckpt", sharp_tree(), data=cartpole_data_settings(**settings))
    with pytest.raises(ConfigError, match=rf"^{message}$"):
        load_reward(path)


USER_LABELLER = """
import torch
from ddt_lightning.data import TrueReward


class CartInside(TrueReward):
    def __call__(self, obs, env_reward):
        return (obs[..., 0].abs() <= 1.0).float()
"""


def test_a_labeller_of_the_users_own_is_built_once_its_module_is_named(tmp_path, monkeypatch):
    from ddt_lightning.config_files import import_modules

    (tmp_path / "user_labellers_a.py").write_text(USER_LABELLER)
    monkeypatch.syspath_prepend(str(tmp_path))
    data = cartpole_data_settings(true_reward={"class_path": "user_labellers_a.CartInside", "init_args": {}})
    path = save_reward_checkpoint(tmp_path / "own.ckpt", sharp_tree(), data=data)
    with pytest.raises(ConfigError, match=r"^the reward's data\.init_args\.true_reward\.class_path must be a "
                                          r"TrueReward subclass whose module is imported \(import it first, or name "
                                          r"it with --import\) but got 'user_labellers_a\.CartInside'\.$"):
        load_reward(path)  # a checkpoint's settings import nothing by themselves
    import_modules(["user_labellers_a"], "--import")
    labels = load_reward(path).true_reward()(torch.tensor([[[0.5, 0, 0, 0], [1.5, 0, 0, 0]]]), torch.zeros(1, 2))
    assert labels.tolist() == [[1.0, 0.0]]


def test_a_users_config_imports_the_modules_its_class_paths_name(tmp_path, monkeypatch):
    from ddt_lightning.config_files import class_config, import_modules

    (tmp_path / "user_labellers_b.py").write_text(USER_LABELLER)
    (tmp_path / "user_broken_c.py").write_text("raise RuntimeError('half-written module')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    data = {"class_path": "ddt_lightning.data.GymPreferenceDataModule",
            "init_args": {"true_reward": {"class_path": "user_labellers_b.CartInside"}}}
    assert class_config(data, "data") == data and "user_labellers_b" in sys.modules
    with pytest.raises(ConfigError, match=r"^labeller\.class_path's module must be an importable module but got "
                                          r"'user_broken_c' \(half-written module\)\.$"):
        class_config({"class_path": "user_broken_c.Labeller"}, "labeller")
    with pytest.raises(ConfigError, match=r"^--import must be an importable module but got 'user_missing_d' \(No "
                                          r"module named 'user_missing_d'\)\.$"):
        import_modules(["user_missing_d"], "--import")


def test_an_env_whose_observations_do_not_fit_the_reward_fails_in_one_line(tree_reward, tmp_path):
    reward, _ = tree_reward
    with pytest.raises(ConfigError, match=r"^env's observation shape must be \(4,\) \(size 4\) as in CartPole-v1, "
                                          r"which the reward was fit on and whose observations give its 2 input "
                                          r"features, but got \(2,\) \(size 2\)\.$"):
        LearnedRewardVecEnvWrapper(DummyVecEnv([lambda: gym.make("MountainCar-v0")]), reward)
    wide = load_reward(save_reward_checkpoint(tmp_path / "wide.ckpt", SoftDecisionTree(3, depth=2)))
    with pytest.raises(ConfigError, match=r"^the reward's input size must be the 2 features its data take from an "
                                          r"env observation but got 3\.$"):
        LearnedRewardWrapper(fixed_horizon_env(), wide)


def test_a_hard_reward_of_a_net_without_one_fails_in_one_line(tmp_path):
    reward = load_reward(save_reward_checkpoint(tmp_path / "mlp.ckpt", MLPReward(2, hidden_sizes=[4])))
    message = r"^hard must be False for a reward net without a hard reward \(MLPReward\) but got True\.$"
    with pytest.raises(ConfigError, match=message):
        LearnedRewardWrapper(fixed_horizon_env(), reward, hard=True)
    with pytest.raises(ConfigError, match=message):
        export(reward, tmp_path / "mlp.pt", hard=True)


def test_a_reward_fit_on_npz_data_says_it_has_no_env(tmp_path, tiny_cartpole):
    tiny_cartpole.data().save_npz(tmp_path / "prefs.npz")
    data = {"_class_path": "ddt_lightning.data.NpzPreferenceDataModule", "path": str(tmp_path / "prefs.npz")}
    reward = load_reward(save_reward_checkpoint(tmp_path / "npz.ckpt", sharp_tree(), data))
    assert reward.env_id is None and reward.observation_shape is None and reward.true_reward() is None
    message = (r"^the reward's data must be made in an env \(such as GymPreferenceDataModule's or "
               r"MNISTPreferenceDataModule's\) to turn env observations into its features but got "
               r"'NpzPreferenceDataModule'\.$")
    with pytest.raises(ConfigError, match=message):
        reward(np.zeros((1, 2), dtype=np.float32))
    with pytest.raises(ConfigError, match=message):
        LearnedRewardWrapper(fixed_horizon_env(), reward)


def test_the_docs_example_runs(tree_reward, tmp_path, monkeypatch):
    import re

    reward, tree = tree_reward
    text = (Path(__file__).resolve().parents[1] / "docs" / "reward.md").read_text(encoding="utf-8")
    code = re.search(r"```python\n(.*?)```", text, flags=re.S).group(1)
    assert len([line for line in code.splitlines() if line.strip()]) <= 10
    # The page's script, on this test's checkpoint and for one PPO update (8 envs x 32 steps).
    code = code.replace('"RUN_ID"', repr(reward.source)).replace("100_000", "256").replace("verbose=1", "verbose=0")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # SB3's default logger makes a folder there
    exec(compile(code, "docs/reward.md", "exec"), {})
    # The exported file is the learned reward, as the page's last comment says: raw observations in, rewards out.
    states = np.random.default_rng(0).uniform(-0.3, 0.3, size=(16, 4)).astype(np.float32)
    exported = torch.jit.load(str(tmp_path / "reward.pt"))(torch.from_numpy(states))
    np.testing.assert_allclose(exported.numpy(), tree_reward_of(tree, states, hard=False), atol=1e-6)
