"""Trajectories, snippet pairs, labels, the gym data module, per-process loaders and the .npz preference file."""

import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ddt_lightning.data import (
    CartPoleUprightReward,
    EnvReward,
    NpzPreferenceDataModule,
    PreferenceData,
    TrajectorySet,
    TrueReward,
    label_preferences,
    load_preferences_npz,
    sample_preference_pairs,
)
from ddt_lightning.data.batches import PairBatches, TrajectoryBatches, eval_loader, train_loader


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


def reordered_reward_trajectories() -> TrajectorySet:
    # Trajectory 0 earns 0.3, 0.7, 1.1; trajectory 1 the same rewards in another order; trajectory 2 earns 0, 0, 0.
    # Summed in step order in float32 the first two come out 2.0999999 and 2.1000001: a rounding, not a preference.
    rewards = torch.tensor([[0.3, 0.7, 1.1], [0.3, 1.1, 0.7], [0.0, 0.0, 0.0]])
    return TrajectorySet.from_padded(torch.arange(9.0).reshape(3, 3, 1), true_rewards=rewards)


def oriented_labels(pairs) -> dict[tuple[int, int], float]:
    """Each pair's label as P(lower trajectory id preferred), keyed by its two trajectory ids."""
    return {tuple(sorted(map(int, ids))): float(label) if ids[0] < ids[1] else 1 - float(label)
            for ids, label in zip(pairs.trajectory, pairs.labels)}


def test_snippets_of_the_same_rewards_in_another_order_tie():
    trajectories = reordered_reward_trajectories()
    returns = trajectories.snippet_true_returns(torch.tensor([0, 1]), torch.tensor([0, 0]), torch.tensor([3, 3]))
    assert returns[0].item() == returns[1].item()
    # Whole trajectories: 3 distinct pairs, of which (0, 1) ties and (0, 2), (1, 2) prefer the rewarded one.
    half = sample_preference_pairs(trajectories, torch.arange(3), 3, snippet_length=None, ties="half",
                                   generator=torch.Generator().manual_seed(0))
    assert oriented_labels(half) == {(0, 1): 0.5, (0, 2): 1.0, (1, 2): 1.0}
    # With ties dropped only the two untied pairs exist: asking for both keeps exactly those, asking for 3 fails.
    dropped = sample_preference_pairs(trajectories, torch.arange(3), 2, snippet_length=None, ties="drop",
                                      generator=torch.Generator().manual_seed(0))
    assert oriented_labels(dropped) == {(0, 2): 1.0, (1, 2): 1.0}
    with pytest.raises(ValueError):
        sample_preference_pairs(trajectories, torch.arange(3), 3, snippet_length=None, ties="drop",
                                generator=torch.Generator().manual_seed(0))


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
    # State values are 6t + s, so a 2-step snippet from step s of trajectory t returns 12t + 2s + 1: distinct
    # snippets never tie, and side 0 is preferred exactly when its 6t + s is larger.
    values = 6 * pairs.trajectory + pairs.start
    assert pairs.labels.tolist() == (values[:, 0] > values[:, 1]).float().tolist()
    assert 0 < pairs.labels.sum() < 20  # both answers occur, so the comparison is not trivially one-sided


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


def test_same_seed_same_data(tiny_cartpole):
    first, second, other = tiny_cartpole.data(seed=3), tiny_cartpole.data(seed=3), tiny_cartpole.data(seed=4)
    torch.testing.assert_close(first.trajectories.states, second.trajectories.states)
    torch.testing.assert_close(first.pairs.labels, second.pairs.labels)
    assert torch.equal(first.pairs.start, second.pairs.start)
    assert not torch.equal(first.trajectories.states, other.trajectories.states)


def test_splits_share_no_trajectory_and_pairs_stay_in_their_split(tiny_cartpole):
    data = tiny_cartpole.data()
    ids = {name: set(data.split_trajectory_ids(name).tolist()) for name in ("train", "val", "test")}
    assert not (ids["train"] & ids["val"]) and not (ids["train"] & ids["test"]) and not (ids["val"] & ids["test"])
    assert sum(len(v) for v in ids.values()) == 12
    for name in ids:
        pairs = data.split_pairs(name)
        assert set(pairs.trajectory.flatten().tolist()) <= ids[name]
        assert len(pairs) == tiny_cartpole.settings[f"num_{name}_pairs"]


def test_generated_data_is_cached_and_reused(tmp_path, tiny_cartpole):
    first = tiny_cartpole.data(cache_dir=str(tmp_path))
    first.setup("fit")
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    second = tiny_cartpole.data(cache_dir=str(tmp_path))
    # The cached copy is what gets loaded: same tensors, no new file.
    torch.testing.assert_close(second.trajectories.states, first.trajectories.states)
    assert torch.equal(second.pairs.trajectory, first.pairs.trajectory)
    assert list(tmp_path.glob("*.npz")) == files


class AngleWithin(TrueReward):
    """1 while |pole angle| <= a limit kept in a private attribute (its repr shows no setting)."""

    def __init__(self, limit: float = 0.1) -> None:
        self._limit = limit

    def __call__(self, obs, env_reward):
        return (obs[..., 2].abs() <= self._limit).float()


def test_labellers_that_print_alike_do_not_share_a_cache_file(tmp_path, tiny_cartpole):
    narrow, wide = (tiny_cartpole.data(cache_dir=str(tmp_path), true_reward=AngleWithin(limit)) for limit in (0.02, 0.2))
    assert repr(narrow.true_reward) == repr(wide.true_reward) and narrow.cache_key() != wide.cache_key()
    narrow.setup("fit")
    wide.setup("fit")  # before, this loaded the narrow labeller's file
    trajectories = wide.trajectories
    angles = trajectories.padded_obs()[..., 1]  # the tiny data keep features 0 and 2
    torch.testing.assert_close(trajectories.true_rewards, (angles.abs() <= 0.2).float())  # 30 steps each, no padding
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_npz_round_trip(tmp_path, tiny_cartpole):
    data = tiny_cartpole.data()
    path = tmp_path / "prefs.npz"
    data.save_npz(path)
    loaded = NpzPreferenceDataModule(str(path))
    torch.testing.assert_close(loaded.trajectories.padded_obs(), data.trajectories.padded_obs())
    torch.testing.assert_close(loaded.pairs.labels, data.pairs.labels)
    assert torch.equal(loaded.trajectory_split, data.trajectory_split)
    assert loaded.feature_names == ("cart_position", "pole_angle")


def test_npz_with_plain_obs_and_no_split(tmp_path, caplog):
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
    # 10 trajectories split 6/2/2 keep the pairs within a split: 15 + 1 + 1 of the 45, and say so.
    assert caplog.messages == [f"{tmp_path / 'p.npz'}: 17 of 45 pairs kept (train 15, val 1, test 1); the other 28 "
                               "have their sides in different splits of the random trajectory split (a `split` array "
                               "in the file chooses the splits instead)."]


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
def test_bad_data_settings_fail_before_any_rollout(tiny_cartpole, overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_cartpole.data(**overrides)


def test_an_env_without_a_default_labeller_must_name_one(tiny_cartpole):
    # CartPole's upright rule would read Pendulum's cos(theta) as a cart position: no silent default.
    message = ("true_reward must be set for Pendulum-v1, which has no default labeller: ddt_lightning.data.EnvReward "
               "(the env's own reward) or a TrueReward subclass of your own but got None.")
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        tiny_cartpole.data(features=None, env_id="Pendulum-v1")


def test_cartpole_without_a_labeller_gets_the_papers(tiny_cartpole):
    data = tiny_cartpole.data()
    assert repr(data.true_reward) == repr(CartPoleUprightReward())


def test_pendulum_with_its_own_reward_builds_with_named_features(tiny_cartpole):
    data = tiny_cartpole.data(features=None, env_id="Pendulum-v1", true_reward=EnvReward())
    assert data.feature_names == ("cos_theta", "sin_theta", "angular_velocity")
    trajectories = data.trajectories
    assert trajectories.feature_names == ("cos_theta", "sin_theta", "angular_velocity")
    # Pendulum's reward -(theta^2 + 0.1 theta_dot^2 + 0.001 u^2) is never positive, and cos^2 + sin^2 = 1.
    assert bool((trajectories.true_rewards <= 0).all())
    torch.testing.assert_close(trajectories.states[:, 0] ** 2 + trajectories.states[:, 1] ** 2,
                               torch.ones(trajectories.states.shape[0]))


@pytest.mark.parametrize(("env_id", "names"), [
    ("Acrobot-v1", ("cos_theta1", "sin_theta1", "cos_theta2", "sin_theta2", "angular_velocity_1",
                    "angular_velocity_2")),
    ("MountainCar-v0", ("position", "velocity")),
    ("MountainCarContinuous-v0", ("position", "velocity")),
])
def test_classic_control_envs_have_feature_names(tiny_cartpole, env_id, names):
    data = tiny_cartpole.data(features=None, env_id=env_id, true_reward=EnvReward())
    assert data.feature_names == names


def test_the_data_module_builds_named_preference_data(tiny_cartpole):
    data = tiny_cartpole.data()
    built = data.data
    assert isinstance(built, PreferenceData)
    # The tiny settings: 12 trajectories split 6/3/3, with 60/20/20 pairs, each pair inside one split.
    assert built.trajectories.num_trajectories == 12 and built.trajectories.states.shape[-1] == 2
    assert data.feature_names == ("cart_position", "pole_angle")
    assert torch.bincount(built.split).tolist() == [6, 3, 3]
    pair_split = built.split[built.pairs.trajectory]
    assert torch.equal(pair_split[:, 0], pair_split[:, 1])
    assert torch.bincount(pair_split[:, 0]).tolist() == [60, 20, 20]


def pair_ids(batch):
    """(first state of side 0, first state of side 1) of each pair: unique, as toy states are numbered."""
    return list(zip(batch["states"][:, 0, 0, 0].tolist(), batch["states"][:, 1, 0, 0].tolist()))


def toy_pairs(num_pairs, snippet_length):
    trajectories = toy_trajectories()
    pairs = sample_preference_pairs(trajectories, torch.arange(3), num_pairs, snippet_length=snippet_length,
                                    ties="half", generator=torch.Generator().manual_seed(0))
    # Toy state values are 6 * trajectory + step, so these are the pair ids pair_ids() reads back.
    first = (pairs.trajectory * 6 + pairs.start).float()
    return trajectories, pairs, list(zip(first[:, 0].tolist(), first[:, 1].tolist()))


@pytest.mark.parametrize("num_processes", [1, 2, 3, 4, 5])  # with 4 and 5, some have no trajectory to score
def test_eval_loader_shards_pairs_then_trajectories_without_repeats(num_processes):
    trajectories, pairs, expected_pairs = toy_pairs(10, snippet_length=2)
    parts = [PairBatches(trajectories, pairs), TrajectoryBatches(trajectories, torch.arange(3))]
    loaders = [eval_loader(parts, 2, num_processes, rank) for rank in range(num_processes)]
    seen_pairs, seen_trajectories = [], []
    for loader in loaders:
        batches = list(loader)
        # Every process runs as many steps (DDP's forward may hold a collective), each of at most 2 items.
        assert len(batches) == len(loader) == len(loaders[0])
        assert all(batch["mask"].shape[0] <= 2 for batch in batches)
        # One loader: the pair batches ("labels"), then the trajectory batches ("true_returns").
        kinds = ["pairs" if "labels" in batch else "trajectories" for batch in batches]
        assert kinds == sorted(kinds) and set(kinds) == {"pairs", "trajectories"}
        for batch, kind in zip(batches, kinds):
            if kind == "pairs":
                seen_pairs += pair_ids(batch)
            else:
                seen_trajectories += batch["states"][:, 0, 0].tolist()
    # Over all processes every pair and every trajectory comes exactly once.
    assert sorted(seen_pairs) == sorted(expected_pairs)
    assert sorted(seen_trajectories) == [0.0, 6.0, 12.0]


def test_each_epoch_shuffles_afresh_and_an_epoch_repeats_its_own_order():
    from ddt_lightning.data.batches import ShuffledIndexBatches

    sampler = ShuffledIndexBatches(num_items=8, batch_size=8, seed=0)
    orders = []
    for epoch in (0, 1, 0):
        sampler.set_epoch(epoch)
        (batch,) = list(sampler)
        orders.append(batch.tolist())
    assert all(sorted(order) == list(range(8)) for order in orders)
    assert orders[0] != orders[1] and orders[0] == orders[2]  # 1 in 40,320 that two epochs agree by chance


def test_a_trajectory_batch_holds_the_summed_true_rewards():
    batch = TrajectoryBatches(toy_trajectories(), torch.arange(3))[[0, 1]]
    # Trajectory 0 is states 0..5 (its rewards sum to 15), trajectory 1 states 6..9 of its 6 padded steps (30).
    assert batch["true_returns"].tolist() == [15.0, 30.0]
    assert batch["mask"].sum(1).tolist() == [6, 4]


def test_a_process_whose_share_of_pairs_is_empty_gets_no_batch():
    from ddt_lightning.data.batches import ShuffledIndexBatches

    # 1 pair over 2 processes: 1 // 2 = 0 each; an empty batch would be a training step with a NaN mean loss.
    for rank in (0, 1):
        sampler = ShuffledIndexBatches(num_items=1, batch_size=4, seed=0, num_replicas=2, rank=rank)
        assert (len(sampler), list(sampler)) == (0, [])


@pytest.mark.parametrize("num_processes", [1, 2, 3])
def test_train_loader_gives_each_process_as_many_distinct_pairs(num_processes):
    trajectories, pairs, expected_pairs = toy_pairs(11, snippet_length=1)

    def epoch(rank, processes):
        loader = train_loader(PairBatches(trajectories, pairs), 3, seed=5, num_replicas=processes, rank=rank)
        loader.sampler.set_epoch(2)
        batches = list(loader)
        assert len(batches) == len(loader)
        return [pair for batch in batches for pair in pair_ids(batch)]

    order = epoch(0, 1)
    assert sorted(order) == sorted(expected_pairs)
    shares = [epoch(rank, num_processes) for rank in range(num_processes)]
    # 11 pairs over P processes: 11 // P each, the same count everywhere (DDP waits for every process), and
    # process r takes items r, r + P, ... of the one-process order, so none is seen twice.
    per_process = 11 // num_processes
    assert [len(share) for share in shares] == [per_process] * num_processes
    interleaved = [shares[i % num_processes][i // num_processes] for i in range(per_process * num_processes)]
    assert interleaved == order[: per_process * num_processes]


def test_each_process_of_a_trainer_gets_its_own_share_of_every_loader(tiny_cartpole):
    data = tiny_cartpole.data()
    seen = {"val": [], "test": [], "predict": [], "train": []}
    for rank in range(2):
        # What the data module reads of its Trainer: the number of processes, this one's rank, and a broadcast.
        data.trainer = SimpleNamespace(world_size=2, global_rank=rank,
                                       strategy=SimpleNamespace(broadcast=lambda value: value))
        for name, loader in (("val", data.val_dataloader()), ("test", data.test_dataloader()),
                             ("predict", data.predict_dataloader()), ("train", data.train_dataloader())):
            for batch in loader:
                kind = "labels" if "labels" in batch else "true_returns"
                seen[name] += [(kind, *row) for row in batch["states"].flatten(start_dim=1).tolist()]
    data.trainer = None
    for name in ("val", "test"):
        # Between them the two processes score each pair and each trajectory of the split exactly once.
        expected = tiny_cartpole.settings[f"num_{name}_pairs"] + len(data.split_trajectory_ids(name))
        assert len(seen[name]) == len(set(seen[name])) == expected
    assert len(seen["predict"]) == len(set(seen["predict"])) == len(data.split_trajectory_ids("test"))
    assert len(seen["train"]) == len(set(seen["train"])) == tiny_cartpole.settings["num_train_pairs"]


def test_a_labeller_without_a_constructor_is_saved_with_no_settings_and_builds_again_the_same():
    saved = {"class_path": "ddt_lightning.data.rewards.EnvReward", "init_args": {}}
    assert EnvReward().class_config() == saved
    # Configs written before held object's (*args, **kwargs) as two settings; they build the same labeller.
    assert EnvReward(args=(), kwargs={}).class_config() == saved
    assert CartPoleUprightReward(x_limit=2.0).class_config()["init_args"] == {
        "x_limit": 2.0, "angle_limit_deg": 12.0, "position_index": 0, "angle_index": 2}


def test_a_drawn_pair_never_pairs_a_snippet_with_itself():
    from ddt_lightning.data.pairs import draw_distinct_pairs

    # Of two snippets the one distinct pair is {0, 1}: a draw of a snippet with itself must be thrown away.
    for seed in range(20):
        assert set(draw_distinct_pairs(2, 1, torch.Generator().manual_seed(seed))[0][0].tolist()) == {0, 1}


def test_split_sizes_round_each_fraction_and_keep_val_and_test_apart():
    from ddt_lightning.data.splits import split_trajectories

    assert torch.bincount(split_trajectories(10, 0.1, 0.3, seed=0), minlength=3).tolist() == [6, 1, 3]
    assert torch.bincount(split_trajectories(10, 0.19, 0.3, seed=0), minlength=3).tolist() == [5, 2, 3]  # 1.9 -> 2


def test_padding_is_neither_a_snippet_step_nor_a_rewarded_step():
    trajectories = TrajectorySet.from_padded(torch.arange(6.0).reshape(2, 3, 1), torch.tensor([2, 3]))
    _, mask = trajectories.snippet_steps(torch.tensor([0, 1]), torch.tensor([0, 0]), torch.tensor([2, 3]), 3)
    assert mask.tolist() == [[True, True, False], [True, True, True]]
    rewarded = TrajectorySet.from_padded(torch.zeros(1, 3, 1), torch.tensor([2]), torch.ones(1, 3))
    assert rewarded.true_rewards.tolist() == [[1.0, 1.0, 0.0]]


def test_an_npz_snippet_without_a_length_runs_from_its_start_to_its_trajectorys_end(tmp_path):
    path = tmp_path / "starts.npz"
    np.savez(path, obs=np.zeros((2, 4, 1), np.float32), lengths=np.array([4, 3]), reward=np.ones((2, 4), np.float32),
             pairs=np.array([[0, 1]]), starts=np.array([[1, 2]]), labels=np.array([1.0], np.float32))
    trajectories, pairs, _ = load_preferences_npz(path)
    assert pairs.length.tolist() == [[3, 1]]
    # The file's reward on the second trajectory's padding step is not a reward.
    assert trajectories.true_rewards.tolist() == [[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 0.0]]
