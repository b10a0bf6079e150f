"""Trajectories, snippet pairs, labels, the CartPole data module and the .npz preference file."""

import math

import numpy as np
import pytest
import torch

from ddt_lightning.data import (
    CartPoleUprightReward,
    GymPreferenceDataModule,
    NpzPreferenceDataModule,
    TrajectorySet,
    label_preferences,
    load_preferences_npz,
    sample_preference_pairs,
)
from ddt_lightning.data.batches import PairBatches

TINY = dict(num_trajectories=12, horizon=30, snippet_length=5, num_train_pairs=40, num_val_pairs=10,
            num_test_pairs=10, val_fraction=0.25, test_fraction=0.25, features=[0, 2])


def test_labels_are_deterministic_at_temperature_zero():
    returns_a = torch.tensor([3.0, 1.0, 2.0])
    returns_b = torch.tensor([1.0, 4.0, 2.0])
    for seed in range(3):
        labels = label_preferences(returns_a, returns_b, 0.0, 0.0, torch.Generator().manual_seed(seed))
        assert labels.tolist() == [1.0, 0.0, 0.5]


def test_bradley_terry_labels_follow_the_temperature():
    generator = torch.Generator().manual_seed(0)
    returns_a, returns_b = torch.full((20000,), 1.0), torch.zeros(20000)
    labels = label_preferences(returns_a, returns_b, temperature=2.0, generator=generator)
    # P(a preferred) = sigmoid(1 / 2).
    assert labels.mean().item() == pytest.approx(1 / (1 + math.exp(-0.5)), abs=0.01)


def test_label_flip_rate():
    generator = torch.Generator().manual_seed(0)
    labels = label_preferences(torch.ones(20000), torch.zeros(20000), flip_rate=0.1, generator=generator)
    assert (1 - labels.mean().item()) == pytest.approx(0.1, abs=0.01)


def toy_trajectories() -> TrajectorySet:
    # Three trajectories of lengths 6, 4, 5 whose per-step true reward is the step's state value.
    obs = torch.arange(18.0).reshape(3, 6, 1)
    lengths = torch.tensor([6, 4, 5])
    return TrajectorySet.from_padded(obs, lengths, true_rewards=obs[..., 0])


def test_snippets_never_cross_episodes():
    trajectories = toy_trajectories()
    pairs = sample_preference_pairs(trajectories, torch.arange(3), 30, snippet_length=3, ties="half",
                                    generator=torch.Generator().manual_seed(0))
    assert len(pairs) == 30
    # Each snippet ends inside its own trajectory.
    assert bool((pairs.start + pairs.length <= trajectories.lengths[pairs.trajectory]).all())
    batch = PairBatches(trajectories, pairs)[list(range(30))]
    states = batch["states"][..., 0]
    # Every state of a snippet belongs to the snippet's trajectory (states 6n..6n+5) and steps are consecutive.
    assert bool(((states // 6) == pairs.trajectory[:, :, None]).all())
    assert bool((states.diff(dim=-1) == 1).all())


def test_pairs_are_distinct_labelled_from_true_returns():
    trajectories = toy_trajectories()
    pairs = sample_preference_pairs(trajectories, torch.arange(3), 20, snippet_length=2,
                                    generator=torch.Generator().manual_seed(1))
    keys = {tuple(sorted(((int(t0), int(s0)), (int(t1), int(s1)))))
            for (t0, t1), (s0, s1) in zip(pairs.trajectory, pairs.start)}
    assert len(keys) == 20
    returns = trajectories.snippet_true_returns(pairs.trajectory, pairs.start, pairs.length)
    assert pairs.labels.tolist() == (returns[:, 0] > returns[:, 1]).float().tolist()


def test_too_many_pairs_is_refused():
    trajectories = toy_trajectories()
    # Lengths 6, 4, 5 with snippets of 4: 3 + 1 + 2 = 6 snippets, 15 distinct pairs.
    with pytest.raises(ValueError, match=r"^num_train_pairs must be <= the 15 distinct snippet pairs"):
        sample_preference_pairs(trajectories, torch.arange(3), 16, snippet_length=4)


def test_snippet_longer_than_shortest_trajectory_is_refused():
    with pytest.raises(ValueError, match=r"^snippet_length must be <= the shortest train trajectory \(4 steps\)"):
        sample_preference_pairs(toy_trajectories(), torch.arange(3), 2, snippet_length=5)


def test_cartpole_upright_reward():
    obs = torch.tensor([[0.0, 0.0, 0.1, 0.0], [2.5, 0.0, 0.0, 0.0], [0.0, 0.0, -0.25, 0.0], [-2.4, 0, 0.2, 0]])
    assert CartPoleUprightReward()(obs, torch.zeros(4)).tolist() == [1.0, 0.0, 0.0, 1.0]


def test_same_seed_same_data(tmp_path):
    first = GymPreferenceDataModule(**TINY, seed=3, cache_dir=None)
    second = GymPreferenceDataModule(**TINY, seed=3, cache_dir=None)
    other = GymPreferenceDataModule(**TINY, seed=4, cache_dir=None)
    torch.testing.assert_close(first.trajectories.states, second.trajectories.states)
    torch.testing.assert_close(first.pairs.labels, second.pairs.labels)
    assert torch.equal(first.pairs.start, second.pairs.start)
    assert not torch.equal(first.trajectories.states, other.trajectories.states)


def test_splits_share_no_trajectory_and_pairs_stay_in_their_split():
    data = GymPreferenceDataModule(**TINY, cache_dir=None)
    ids = {name: set(data.split_trajectory_ids(name).tolist()) for name in ("train", "val", "test")}
    assert not (ids["train"] & ids["val"]) and not (ids["train"] & ids["test"]) and not (ids["val"] & ids["test"])
    assert sum(len(v) for v in ids.values()) == 12
    for name in ids:
        pairs = data.split_pairs(name)
        assert set(pairs.trajectory.flatten().tolist()) <= ids[name]
        assert len(pairs) == TINY[f"num_{name}_pairs"]


def test_generated_data_is_cached_and_reused(tmp_path):
    first = GymPreferenceDataModule(**TINY, cache_dir=str(tmp_path))
    first.setup("fit")
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    second = GymPreferenceDataModule(**TINY, cache_dir=str(tmp_path))
    # The cached copy is what gets loaded: same tensors, no new file.
    torch.testing.assert_close(second.trajectories.states, first.trajectories.states)
    assert torch.equal(second.pairs.trajectory, first.pairs.trajectory)
    assert list(tmp_path.glob("*.npz")) == files


def test_npz_round_trip(tmp_path):
    data = GymPreferenceDataModule(**TINY, cache_dir=None)
    path = tmp_path / "prefs.npz"
    data.save_npz(path)
    loaded = NpzPreferenceDataModule(str(path))
    torch.testing.assert_close(loaded.trajectories.padded_obs(), data.trajectories.padded_obs())
    torch.testing.assert_close(loaded.pairs.labels, data.pairs.labels)
    assert torch.equal(loaded.trajectory_split, data.trajectory_split)
    assert loaded.feature_names == ("cart_position", "pole_angle")


def test_npz_with_plain_obs_and_no_split(tmp_path):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(10, 8, 3)).astype(np.float32)
    pairs = np.array([[i, j] for i in range(10) for j in range(i + 1, 10)])
    labels = rng.integers(0, 2, size=len(pairs)).astype(np.float32)
    np.savez(tmp_path / "p.npz", obs=obs, pairs=pairs, labels=labels)
    data = NpzPreferenceDataModule(str(tmp_path / "p.npz"), val_fraction=0.2, test_fraction=0.2)
    assert data.input_dim == 3
    sides = data.trajectory_split[data.pairs.trajectory]
    # Pairs across splits were dropped; the ones kept are whole trajectories.
    assert bool((sides[:, 0] == sides[:, 1]).all()) and bool((data.pairs.length == 8).all())


def write_npz(path, **overrides):
    arrays = dict(obs=np.zeros((4, 5, 2), np.float32), pairs=np.array([[0, 1], [2, 3]]),
                  labels=np.array([1.0, 0.0], np.float32), split=np.array([0, 0, 1, 2]))
    arrays.update(overrides)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return str(path)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"labels": None}, r"p.npz must be an .npz file with a 'labels' array"),
        ({"obs": np.zeros((4, 5), np.float32)}, r"obs must be an array \[N, T, \*state_shape\] but got \(4, 5\)."),
        ({"pairs": np.array([[0, 9], [2, 3]])}, r"pairs must be trajectory ids in \[0, 4\)"),
        ({"labels": np.array([1.5, 0.0], np.float32)}, r"labels must be in \[0, 1\]"),
        ({"labels": np.array([1.0], np.float32)}, r"labels must be an array \[M\] with M=2 but got \(1,\)."),
        ({"obs": np.full((4, 5, 2), np.nan, np.float32)}, r"observations must be finite \(no NaN or inf\)"),
        ({"split": np.array([0, 0, 0, 0])}, r"the val split must be non-empty"),
        ({"split": np.array([0, 1, 1, 2])}, r"pairs must be within one split"),
    ],
)
def test_bad_npz_files_fail_with_one_clear_message(tmp_path, overrides, message):
    with pytest.raises(ValueError, match=message):
        NpzPreferenceDataModule(write_npz(tmp_path / "p.npz", **overrides))


def test_truncated_npz_is_refused(tmp_path):
    path = tmp_path / "p.npz"
    write_npz(path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=r"^path must be a readable .npz preference file"):
        load_preferences_npz(path)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"env_id": "NoSuchEnv-v0"}, "env_id must be a registered gymnasium environment id but got 'NoSuchEnv-v0'."),
        ({"features": [0, 7]}, r"features must be indices in \[0, 4\) for CartPole-v1 but got \[0, 7\]."),
        ({"snippet_length": 31}, r"snippet_length must be <= horizon \(30\) but got 31."),
        ({"num_train_pairs": 10**9}, r"num_train_pairs must be <= the \d+ distinct snippet pairs of the train split"),
        ({"test_fraction": 0.01}, r"the test split must be non-empty \(at least one of 12 trajectories\)"),
        ({"ties": "keep"}, r"ties must be one of \{'drop', 'half'\} but got 'keep'."),
    ],
)
def test_bad_data_settings_fail_before_any_rollout(overrides, message):
    with pytest.raises(ValueError, match=message):
        GymPreferenceDataModule(**{**TINY, **overrides}, cache_dir=None)
