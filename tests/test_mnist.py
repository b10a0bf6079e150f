"""The MNIST gridworld env and preference data, on tiny IDX files written here (no network, no MNIST copy)."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import ddt_lightning  # noqa: F401  (registers the env)
from ddt_lightning.checks import require_finite
from ddt_lightning.data import SPLIT_CODES, MNISTPreferenceDataModule
from ddt_lightning.envs import MNIST_GRIDWORLD_ID, MNISTGridworldEnv

REPO = Path(__file__).resolve().parents[1]


def write_idx(path: Path, array: np.ndarray) -> None:
    """Write a uint8 array in the IDX format: magic (0, 0, 0x08 = ubyte, ndim), big-endian dims, data."""
    header = struct.pack(">BBBB", 0, 0, 0x08, array.ndim) + struct.pack(f">{array.ndim}I", *array.shape)
    path.write_bytes(header + array.astype(np.uint8).tobytes())


def fake_digits(labels: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Distinct noisy 28x28 images whose digit ``d`` shows as a bright bar on rows ``2d+4 .. 2d+5``."""
    images = rng.integers(0, 60, size=(labels.size, 28, 28))
    for n, digit in enumerate(labels):
        images[n, 2 * digit + 4: 2 * digit + 6, 4:24] = 255
    return images.astype(np.uint8)


def write_raw_mnist(root: Path, counts: dict[str, int], num_digits: int = 10, shuffle: bool = True
                    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Write ``root/MNIST/raw`` with ``counts[prefix]`` fake images per split (digits ``0..num_digits-1``)."""
    raw = root / "MNIST" / "raw"
    raw.mkdir(parents=True)
    rng = np.random.default_rng(0)
    written = {}
    for prefix, count in counts.items():
        labels = np.arange(count) % num_digits
        if shuffle:
            rng.shuffle(labels)
        images = fake_digits(labels, rng)
        write_idx(raw / f"{prefix}-images-idx3-ubyte", images)
        write_idx(raw / f"{prefix}-labels-idx1-ubyte", labels)
        written[prefix] = (images, labels)
    return written


@pytest.fixture(scope="module")
def mnist_root(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """A root with ``MNIST/raw`` holding 200 train and 60 test images (every digit), and the arrays written."""
    root = tmp_path_factory.mktemp("mnist")
    return root, write_raw_mnist(root, {"train": 200, "t10k": 60})


def small_data(root: Path, **overrides) -> MNISTPreferenceDataModule:
    settings = dict(root=str(root), download=False, num_train_trajectories=20, num_val_trajectories=10,
                    num_test_trajectories=10, snippet_length=4, num_train_pairs=60, num_val_pairs=20,
                    num_test_pairs=20, max_steps=30)
    settings.update(overrides)
    return MNISTPreferenceDataModule(**settings)


def test_env_passes_check_env_and_renders_terminal_in_green(mnist_root):
    root, _ = mnist_root
    env = gym.make(MNIST_GRIDWORLD_ID, root=str(root), download=False, render_mode="rgb_array")
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (1, 28, 28) and obs.dtype == np.uint8
    frame = env.render()
    pitch = 32  # 28-pixel cell + 2-pixel frame each side
    assert frame.shape == (5 * pitch, 5 * pitch, 3)
    terminal = frame[4 * pitch: 5 * pitch, 4 * pitch: 5 * pitch]
    assert (terminal[0, :] == (0, 200, 0)).all() and (terminal[:, -1] == (0, 200, 0)).all()
    assert not (frame[0, :pitch] == (0, 200, 0)).all()
    # The agent's (top-left) digit is drawn in red; the others in grey, at the pixels of their images.
    grid = env.unwrapped.grid_image_ids
    agent_cell, other_cell = frame[2:30, 2:30], frame[2:30, pitch + 2: pitch + 30]
    assert (agent_cell[..., 0] == obs[0]).all() and (agent_cell[..., 1] < agent_cell[..., 0]).any()
    assert all((other_cell[..., c] == env.unwrapped.images[grid[0, 1]]).all() for c in range(3))


def test_same_seed_gives_same_grid(mnist_root):
    root, _ = mnist_root
    env = MNISTGridworldEnv(root=root, download=False, digits=(0, 1, 2))
    env.reset(seed=7)
    first = env.grid_image_ids.copy()
    env.reset(seed=8)
    other = env.grid_image_ids.copy()
    env.reset(seed=7)
    assert (env.grid_image_ids == first).all()
    assert not (other == first).all()


def test_every_cell_shows_an_image_of_its_label(mnist_root):
    root, written = mnist_root
    images, labels = written["train"]
    env = MNISTGridworldEnv(root=root, download=False, digits=(2, 5, 9), render_mode="rgb_array")
    env.reset(seed=3)
    for row in range(5):
        for column in range(5):
            image_id = env.grid_image_ids[row, column]
            assert env.grid_labels[row, column] == labels[image_id] and labels[image_id] in (2, 5, 9)
            # The digit is recognisable from the pixels we wrote: its bright bar sits on rows 2d+4.
            shown = env.images[image_id]
            assert (shown == images[image_id]).all()
            assert shown[2 * labels[image_id] + 4, 10] == 255
    # Walking right along the top row, each observation is the cell's image and info names its digit.
    obs, info = env.reset(seed=3)
    for column in range(5):
        assert (obs[0] == images[env.grid_image_ids[0, column]]).all()
        assert info["digit"] == labels[info["image_id"]] and info["position"] == (0, column)
        obs, *_, info = env.step(1)


def test_episode_return_is_sum_of_digit_rewards_and_step_limit_truncates(mnist_root):
    root, written = mnist_root
    _, labels = written["train"]
    env = MNISTGridworldEnv(root=root, download=False, digits=(0, 1, 3), digit_rewards={0: 2.0, 1: -1.0, 3: 0.5},
                            max_steps=6)
    _, info = env.reset(seed=0)
    expected, total = 0.0, 0.0
    for action in (0, 3, 1, 1, 2, 2):  # up and left hit the wall; 6 steps reach (2, 2), not the terminal
        acted_in = {0: 2.0, 1: -1.0, 3: 0.5}[int(labels[info["image_id"]])]
        expected += acted_in
        _, reward, terminated, truncated, info = env.step(action)
        assert reward == acted_in  # the cell acted in, not the one moved into
        total += reward
    assert info["position"] == (2, 2) and not terminated and truncated
    assert total == pytest.approx(expected)
    # Four moves right and four down reach the 5x5 terminal cell; on 3x3, two of each.
    env = MNISTGridworldEnv(root=root, download=False)
    env.reset(seed=0)
    assert [env.step(action)[2] for action in (1, 1, 1, 1, 2, 2, 2, 2)] == [False] * 7 + [True]
    env = MNISTGridworldEnv(root=root, download=False, grid_size=3)
    env.reset(seed=0)
    assert [env.step(action)[2] for action in (1, 1, 2, 2)] == [False, False, False, True]
    # Reaching the terminal on the last allowed step ends the episode as terminated, not truncated.
    env = MNISTGridworldEnv(root=root, download=False, grid_size=3, max_steps=4)
    env.reset(seed=0)
    assert [env.step(action)[2:4] for action in (1, 1, 2, 2)] == [(False, False)] * 3 + [(True, False)]


def test_trajectory_reward_is_sum_of_digit_labels(mnist_root):
    root, written = mnist_root
    data = small_data(root, digits=list(range(10)))
    trajectories = data.trajectories
    for n in range(trajectories.num_trajectories):
        ids = trajectories.state_index[n, : trajectories.lengths[n]]
        split = "t10k" if data.trajectory_split[n] == SPLIT_CODES["test"] else "train"
        raw_labels = written[split][1][data.image_source[ids].numpy()]
        assert float(trajectories.true_rewards[n].sum()) == pytest.approx(float(raw_labels.sum()))
    mapped = small_data(root, digits=[0, 1], digit_rewards={0: 2.0, 1: -1.0}, mode="sequences", min_length=5,
                        max_length=9)
    trajectories = mapped.trajectories
    lengths = trajectories.lengths
    assert int(lengths.min()) >= 5 and int(lengths.max()) <= 9 and lengths.unique().numel() > 1
    for n in range(trajectories.num_trajectories):
        digits = mapped.image_labels[trajectories.state_index[n, : lengths[n]]]
        expected = 2.0 * int((digits == 0).sum()) - int((digits == 1).sum())
        assert float(trajectories.true_rewards[n].sum()) == pytest.approx(expected)


@pytest.mark.parametrize("mode", ["gridworld", "sequences"])
def test_trajectory_images_stay_in_digit_set_and_split(mnist_root, mode):
    root, written = mnist_root
    data = small_data(root, digits=[3, 7], mode=mode, min_length=4, max_length=12)
    trajectories = data.trajectories
    assert trajectories.states.shape[1:] == (1, 28, 28) and trajectories.states.dtype == torch.float32
    used = {}
    for name, code in SPLIT_CODES.items():
        ids = torch.cat([trajectories.state_index[n, : trajectories.lengths[n]]
                         for n in data.split_trajectory_ids(name)])
        assert (data.image_split[ids] == code).all()
        raw_images, raw_labels = written["t10k" if name == "test" else "train"]
        source = data.image_source[ids].numpy()
        assert set(raw_labels[source].tolist()) <= {3, 7}
        assert torch.equal(trajectories.states[ids, 0], torch.from_numpy(raw_images[source]).float() / 255)
        used[name] = set(source.tolist())
    # Validation images are held out from the training images.
    assert not used["train"] & used["val"]
    pairs = data.split_pairs("test")
    assert (data.trajectory_split[pairs.trajectory] == SPLIT_CODES["test"]).all()
    assert (pairs.length == 4).all()


def test_epsilon_zero_walks_straight_to_the_terminal(mnist_root):
    root, _ = mnist_root
    data = small_data(root, grid_size=4, epsilon=0.0, snippet_length=3, num_train_pairs=20, num_val_pairs=5,
                      num_test_pairs=5)
    assert (data.trajectories.lengths == 6).all()  # 2 * (4 - 1) moves


def test_bad_settings_fail_with_one_line(mnist_root, tmp_path):
    root, _ = mnist_root
    cases = [
        (dict(digits=[]), "digits must be a non-empty list of digits in 0-9 but got []."),
        (dict(digits=[0, 12]), "digits must be a list of digits in 0-9 but got [0, 12]."),
        (dict(grid_size=1), "grid_size must be an integer >= 2 but got 1."),
        (dict(digits=[0, 1], digit_rewards={0: 1.0}),
         "digit_rewards must be a reward for each digit in [0, 1] but got {0: 1.0}."),
        (dict(mode="sequences", min_length=5, snippet_length=6),
         "snippet_length must be <= the shortest trajectory (min_length = 5) but got 6."),
    ]
    for settings, message in cases:
        with pytest.raises(ValueError, match=re.escape(message)):
            small_data(root, **settings)
    with pytest.raises(ValueError, match=re.escape("grid_size must be an integer >= 2 but got 1.")):
        MNISTGridworldEnv(root=root, download=False, grid_size=1)
    with pytest.raises(ValueError, match=re.escape("digits must be a list of digits in 0-9 but got [-1].")):
        MNISTGridworldEnv(root=root, download=False, digits=[-1])
    # Gridworld lengths are only known after the rollouts; greedy 3x3 episodes take 4 steps.
    data = small_data(root, grid_size=3, epsilon=0.0, snippet_length=5)
    with pytest.raises(ValueError, match=re.escape(
            "snippet_length must be <= the shortest train trajectory (4 steps) but got 5.")):
        data.setup("fit")
    # 20 train images of 3s: a 1% validation share rounds to none.
    with pytest.raises(ValueError, match=re.escape(
            "the val image pool must be non-empty (MNIST train images of digits [3]) but got 0.")):
        small_data(root, digits=[3], val_image_fraction=0.01).setup("fit")
    missing = re.escape(f"root must be a folder whose MNIST/raw holds the four raw MNIST files "
                        f"(train-images-idx3-ubyte, train-labels-idx1-ubyte, t10k-images-idx3-ubyte, "
                        f"t10k-labels-idx1-ubyte) as {tmp_path}/MNIST/raw/<name>, or set download: true but got '{tmp_path}'.")
    with pytest.raises(ValueError, match=missing) as error:
        small_data(tmp_path).setup("fit")
    assert "\n" not in str(error.value)
    with pytest.raises(ValueError, match=missing):
        MNISTGridworldEnv(root=tmp_path, download=False)


def test_a_failed_download_is_one_line_naming_the_root(tmp_path, monkeypatch):
    from ddt_lightning.envs import mnist_images

    def offline(root, train, download):  # torchvision's MNIST with no network
        raise RuntimeError("Error downloading train-images-idx3-ubyte.gz")

    monkeypatch.setattr(mnist_images, "MNIST", offline)
    with pytest.raises(ValueError) as error:
        mnist_images.load_mnist(tmp_path, train=True, download=True)
    assert str(error.value) == (
        "root must be a folder whose MNIST/raw holds the four raw MNIST files (train-images-idx3-ubyte, "
        "train-labels-idx1-ubyte, t10k-images-idx3-ubyte, t10k-labels-idx1-ubyte) as "
        f"{tmp_path}/MNIST/raw/<name> (the download failed: Error downloading train-images-idx3-ubyte.gz) but got "
        f"'{tmp_path}'.")


def test_a_missing_relative_root_names_the_folder_it_was_read_from_and_leaves_no_folder(tmp_path, monkeypatch):
    from ddt_lightning.envs import mnist_images

    def offline(root, train, download):  # torchvision's download: it makes MNIST/raw, then finds no network
        (Path(root) / "MNIST" / "raw").mkdir(parents=True, exist_ok=True)
        raise RuntimeError("Error downloading train-images-idx3-ubyte.gz")

    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError) as error:
        mnist_images.load_mnist("data", train=True, download=False)
    assert str(error.value).endswith(f"as data/MNIST/raw/<name>, or set download: true (a relative path is read from "
                                     f"the current folder, {tmp_path}) but got 'data'.")
    monkeypatch.setattr(mnist_images, "MNIST", offline)
    with pytest.raises(ValueError, match="the download failed"):
        mnist_images.load_mnist("data", train=True, download=True)
    assert list(tmp_path.iterdir()) == []  # the empty data/MNIST/raw is taken away again
    (tmp_path / "kept").mkdir()
    with pytest.raises(ValueError):
        mnist_images.load_mnist(tmp_path / "kept", train=True, download=True)
    assert [path.name for path in tmp_path.iterdir()] == ["kept"]  # a root that was there stays
    assert list((tmp_path / "kept").iterdir()) == []


@pytest.mark.parametrize(("values", "bad"), [([1.0, float("nan")], 1), ([float("inf"), -float("inf")], 2),
                                             ([6e4, 6e4, float("inf")], 1)])
def test_require_finite_still_counts_non_finite_values_after_its_sum_shortcut(values, bad):
    # The sum shortcut spares MNIST's 200 MB states a same-sized temporary; inf - inf and overflowing
    # float16 sums must not fool it either way.
    require_finite(torch.tensor([6e4, 6e4], dtype=torch.float16), "states")  # sum overflows, entries finite
    message = f"states must be finite (no NaN or inf) but got {bad} non-finite values."
    with pytest.raises(ValueError, match=re.escape(message)):
        require_finite(torch.tensor(values, dtype=torch.float16), "states")


@pytest.mark.slow
@pytest.mark.parametrize(("config", "experiment_name"),
                         [("mnist.yaml", "mnist"), ("mnist_digits.yaml", "mnist_digits")])
def test_cli_fit_on_tiny_idx_files_logs_a_run(mnist_root, tmp_path, monkeypatch, config, experiment_name):
    from mlflow.tracking import MlflowClient

    from ddt_lightning.cli import cli_main

    root, _ = mnist_root
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    cli_main([
        "fit", "--config", str(REPO / "configs" / config),
        "--trainer.max_epochs", "2", "--trainer.enable_progress_bar", "false",
        "--trainer.logger.init_args.tracking_uri", uri,
        "--data.init_args.root", str(root), "--data.init_args.download", "false",
        "--data.init_args.num_train_trajectories", "20", "--data.init_args.num_val_trajectories", "10",
        "--data.init_args.num_test_trajectories", "10", "--data.init_args.snippet_length", "4",
        "--data.init_args.num_train_pairs", "60", "--data.init_args.num_val_pairs", "20",
        "--data.init_args.num_test_pairs", "20",
        "--model.reward_net.init_args.depth", "1",  # mnist.yaml's; a depth-6 tree's diagnostics take a minute
    ])
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name(experiment_name)
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FINISHED"
    for key in ("train/loss", "val/pref_acc", "test/pref_acc", "test/pref_acc_hard", "test/return_spearman"):
        assert key in run.data.metrics
    assert 0.0 <= run.data.metrics["test/pref_acc"] <= 1.0
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert "config.yaml" in artifacts


def test_random_sequences_reach_both_ends_of_their_length_range():
    from ddt_lightning.data.mnist import random_sequences

    assert {len(s) for s in random_sequences(5, 200, 2, 3, torch.Generator().manual_seed(0))} == {2, 3}
