"""LightningDataModules that serve preference pairs: generated from a gymnasium env, or read from a file."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import lightning.pytorch as pl
import torch
from torch.utils.data import DataLoader

from ddt_lightning.checks import require, require_fraction, require_int_at_least
from ddt_lightning.data.batches import PairBatches, TrajectoryBatches, move_batch, whole_batch_loader
from ddt_lightning.data.gym import observation_size, random_rollouts
from ddt_lightning.data.npz import SPLIT_CODES, load_preferences_npz, save_preferences_npz
from ddt_lightning.data.pairs import check_preference_settings, count_distinct_pairs, sample_preference_pairs
from ddt_lightning.data.rewards import CartPoleUprightReward, TrueReward
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet

# Readable names for the observations of environments we know.
KNOWN_FEATURE_NAMES = {
    "CartPole-v1": ("cart_position", "cart_velocity", "pole_angle", "pole_angular_velocity"),
}
# Bump when the generated data would change for the same settings.
_CACHE_VERSION = 1


class PreferenceDataModule(pl.LightningDataModule):
    """Base class: subclasses implement :meth:`build`; this class splits, batches and exports.

    Args:
        batch_size: preference pairs per training batch.
        eval_batch_size: pairs or trajectories per validation/test/predict batch.
    """

    def __init__(self, batch_size: int = 64, eval_batch_size: int = 512) -> None:
        super().__init__()
        require_int_at_least(batch_size, "batch_size", 1)
        require_int_at_least(eval_batch_size, "eval_batch_size", 1)
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self._built: tuple[TrajectorySet, PreferencePairs, torch.Tensor] | None = None

    def build(self) -> tuple[TrajectorySet, PreferencePairs, torch.Tensor]:
        """Return all trajectories, all pairs, and each trajectory's split code ``[N]`` (0/1/2)."""
        raise NotImplementedError

    @property
    def trajectories(self) -> TrajectorySet:
        """All trajectories of every split (built on first use)."""
        return self._data()[0]

    @property
    def pairs(self) -> PreferencePairs:
        """All labelled pairs of every split."""
        return self._data()[1]

    @property
    def trajectory_split(self) -> torch.Tensor:
        """Split code of each trajectory: 0 train, 1 val, 2 test."""
        return self._data()[2]

    @property
    def input_dim(self) -> int:
        """Number of features of one flattened state, for the model."""
        return self.trajectories.input_dim

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Name of each input feature."""
        names = self.trajectories.feature_names
        return names or tuple(f"x{i}" for i in range(self.input_dim))

    @property
    def state_labels(self) -> torch.Tensor | None:
        """A class label per state ``[S]`` (e.g. the digit of an image) for per-class diagnostics, or ``None``."""
        return None

    def true_state_reward(self, states: torch.Tensor) -> torch.Tensor | None:
        """The true reward of any states ``[..., *state_shape] -> [...]``, or ``None`` when it is not a function of them."""
        return None

    def _data(self) -> tuple[TrajectorySet, PreferencePairs, torch.Tensor]:
        if self._built is None:
            trajectories, pairs, split = self.build()
            pair_split = split[pairs.trajectory]
            require(bool((pair_split[:, 0] == pair_split[:, 1]).all()), "pairs",
                    "within one split (both sides' trajectories in the same split)", "pairs across splits")
            for name, code in SPLIT_CODES.items():
                require(bool((split == code).any()), f"the {name} split", "non-empty (at least one trajectory)",
                        "0 trajectories")
                require(bool((pair_split[:, 0] == code).any()), f"the {name} split", "non-empty (at least one pair)",
                        "0 pairs")
            self._built = trajectories, pairs, split
        return self._built

    def split_pairs(self, name: str) -> PreferencePairs:
        """The pairs of one split (``"train"``, ``"val"`` or ``"test"``)."""
        return self.pairs.select(self.trajectory_split[self.pairs.trajectory[:, 0]] == SPLIT_CODES[name])

    def split_trajectory_ids(self, name: str) -> torch.Tensor:
        """Indices of the trajectories of one split."""
        return torch.nonzero(self.trajectory_split == SPLIT_CODES[name]).flatten()

    def setup(self, stage: str) -> None:
        """Build (or load from cache) the data once; every stage shares it."""
        self._data()

    def train_dataloader(self) -> DataLoader:
        """Shuffled batches of training pairs, in an order fixed by the global seed and the epoch."""
        pairs = PairBatches(self.trajectories, self.split_pairs("train"))
        return whole_batch_loader(pairs, self.batch_size, shuffle=True, seed=torch.initial_seed())

    def _eval_loaders(self, name: str) -> list[DataLoader]:
        # Loader 0 scores pairs; loader 1, when the true reward is known, scores whole trajectories.
        loaders = [whole_batch_loader(PairBatches(self.trajectories, self.split_pairs(name)), self.eval_batch_size,
                                      False)]
        if self.trajectories.true_rewards is not None:
            loaders.append(self._trajectory_loader(name))
        return loaders

    def _trajectory_loader(self, name: str) -> DataLoader:
        batches = TrajectoryBatches(self.trajectories, self.split_trajectory_ids(name))
        return whole_batch_loader(batches, self.eval_batch_size, False)

    def val_dataloader(self) -> list[DataLoader]:
        """Validation pairs, then validation trajectories when the true reward is known."""
        return self._eval_loaders("val")

    def test_dataloader(self) -> list[DataLoader]:
        """Test pairs, then test trajectories when the true reward is known."""
        return self._eval_loaders("test")

    def predict_dataloader(self) -> DataLoader:
        """Whole test trajectories, for per-step reward predictions."""
        return self._trajectory_loader("test")

    def transfer_batch_to_device(
        self, batch: dict[str, torch.Tensor], device: torch.device, dataloader_idx: int
    ) -> dict[str, torch.Tensor]:
        """Move one of this module's batches (always a flat dict of tensors) to ``device``."""
        # Lightning's default walks any collection generically: ~2% of a CartPole step for 3 tensors.
        return move_batch(batch, device)

    def save_npz(self, path: str | Path) -> None:
        """Export every split's trajectories, pairs and labels in the documented ``.npz`` format."""
        save_preferences_npz(path, self.trajectories, self.pairs, self.trajectory_split)


def split_trajectories(num_trajectories: int, val_fraction: float, test_fraction: float, seed: int) -> torch.Tensor:
    """Randomly assign each trajectory a split code; every split gets at least one trajectory or this fails."""
    num_val = round(val_fraction * num_trajectories)
    num_test = round(test_fraction * num_trajectories)
    num_train = num_trajectories - num_val - num_test
    for name, count in (("train", num_train), ("val", num_val), ("test", num_test)):
        require(count >= 1, f"the {name} split", f"non-empty (at least one of {num_trajectories} trajectories)",
                f"{count} trajectories")
    codes = torch.cat((torch.zeros(num_train), torch.ones(num_val), torch.full((num_test,), 2))).long()
    return codes[torch.randperm(num_trajectories, generator=torch.Generator().manual_seed(seed))]


def sample_pairs_per_split(
    trajectories: TrajectorySet,
    split: torch.Tensor,
    num_pairs: dict[str, int],
    snippet_length: int | None,
    temperature: float,
    flip_rate: float,
    ties: str,
    generator: torch.Generator,
) -> PreferencePairs:
    """Labelled pairs drawn within each split (``num_pairs[name]`` each, train then val then test), concatenated."""
    pairs = [
        sample_preference_pairs(
            trajectories, torch.nonzero(split == code).flatten(), num_pairs[name], snippet_length,
            temperature, flip_rate, ties, generator, split_name=name,
        )
        for name, code in SPLIT_CODES.items()
    ]
    return PreferencePairs(*(torch.cat([getattr(p, f) for p in pairs]) for f in
                             ("trajectory", "start", "length", "labels")))


class GymPreferenceDataModule(PreferenceDataModule):
    """Preferences over snippets of seeded random-policy rollouts of a gymnasium env (the paper's setup).

    Args:
        env_id: gymnasium id with a Box observation space.
        features: indices of the raw observation the tree sees (CartPole: 0 cart position, 2 pole angle).
        feature_names: names for those features (default: known names for the env, else ``obs_<i>``).
        true_reward: the ground-truth per-step reward that labels preferences.
        num_trajectories: rollouts to generate, split by trajectory into train/val/test.
        horizon: steps per rollout; the done flag is ignored and stepping continues past it.
        val_fraction: share of trajectories held out for validation.
        test_fraction: share of trajectories held out for testing.
        snippet_length: steps per snippet; each snippet lies inside one trajectory.
        num_train_pairs: labelled pairs drawn among training trajectories.
        num_val_pairs: pairs drawn among validation trajectories.
        num_test_pairs: pairs drawn among test trajectories.
        temperature: 0 for deterministic labels, else Bradley-Terry sampling at this temperature.
        flip_rate: probability of flipping each label (label noise).
        ties: ``"drop"`` tied pairs (and draw others) or keep them as ``"half"`` (label 0.5).
        seed: seed of rollouts, splits and pair sampling.
        cache_dir: folder for generated data keyed by these settings; ``None`` disables the cache.
    """

    def __init__(
        self,
        env_id: str = "CartPole-v1",
        features: list[int] | None = None,
        feature_names: list[str] | None = None,
        true_reward: TrueReward | None = None,
        num_trajectories: int = 200,
        horizon: int = 100,
        val_fraction: float = 0.2,
        test_fraction: float = 0.2,
        snippet_length: int = 20,
        num_train_pairs: int = 2000,
        num_val_pairs: int = 500,
        num_test_pairs: int = 500,
        temperature: float = 0.0,
        flip_rate: float = 0.0,
        ties: str = "drop",
        seed: int = 0,
        cache_dir: str | None = ".cache/ddt_lightning",
        batch_size: int = 64,
        eval_batch_size: int = 512,
    ) -> None:
        super().__init__(batch_size=batch_size, eval_batch_size=eval_batch_size)
        self.save_hyperparameters()
        require_int_at_least(num_trajectories, "num_trajectories", 3)
        require_int_at_least(horizon, "horizon", 1)
        require_int_at_least(snippet_length, "snippet_length", 1)
        require(snippet_length <= horizon, "snippet_length", f"<= horizon ({horizon})", snippet_length)
        require_fraction(val_fraction, "val_fraction", open_right=True)
        require_fraction(test_fraction, "test_fraction", open_right=True)
        check_preference_settings(temperature, flip_rate, ties)
        obs_size = observation_size(env_id)
        features = list(range(obs_size)) if features is None else list(features)
        require(len(features) >= 1, "features", "a non-empty list of observation indices", features)
        for index in features:
            require(isinstance(index, int) and 0 <= index < obs_size, "features",
                    f"indices in [0, {obs_size}) for {env_id}", features)
        known = KNOWN_FEATURE_NAMES.get(env_id, tuple(f"obs_{i}" for i in range(obs_size)))
        names = tuple(feature_names) if feature_names is not None else tuple(known[i] for i in features)
        require(len(names) == len(features), "feature_names", f"{len(features)} names, one per feature", list(names))
        self.env_id, self.features, self.names = env_id, features, names
        self.true_reward = true_reward if true_reward is not None else CartPoleUprightReward()
        self.num_trajectories, self.horizon = num_trajectories, horizon
        self.val_fraction, self.test_fraction = val_fraction, test_fraction
        self.snippet_length = snippet_length
        self.num_pairs = {"train": num_train_pairs, "val": num_val_pairs, "test": num_test_pairs}
        self.temperature, self.flip_rate, self.ties, self.seed = temperature, flip_rate, ties, seed
        self.cache_dir = cache_dir
        # Fail now, before any rollout, on splits that are empty or too small for the pairs asked.
        self._planned_split = split_trajectories(num_trajectories, val_fraction, test_fraction, seed)
        for name, code in SPLIT_CODES.items():
            require_int_at_least(self.num_pairs[name], f"num_{name}_pairs", 1)
            lengths = torch.full((int((self._planned_split == code).sum()),), horizon)
            distinct = count_distinct_pairs(lengths, snippet_length)
            require(self.num_pairs[name] <= distinct, f"num_{name}_pairs",
                    f"<= the {distinct} distinct snippet pairs of the {name} split", self.num_pairs[name])

    @property
    def input_dim(self) -> int:
        """Number of selected features (known without generating any data)."""
        return len(self.features)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the selected features."""
        return self.names

    def true_state_reward(self, states: torch.Tensor) -> torch.Tensor | None:
        """The true reward of feature states ``[..., D]``, when it reads only the selected features (else ``None``).

        The selected features are put back at their raw observation indices; the rest stay 0 and are unread.
        """
        indices = self.true_reward.observation_indices()
        if indices is None or not set(indices) <= set(self.features):
            return None
        raw = states.new_zeros(*states.shape[:-1], observation_size(self.env_id))
        raw[..., self.features] = states
        return self.true_reward(raw, states.new_zeros(states.shape[:-1]))

    def cache_key(self) -> str:
        """A hash of every setting that changes the generated data."""
        settings = {
            "version": _CACHE_VERSION, "env_id": self.env_id, "features": self.features, "names": self.names,
            "true_reward": repr(self.true_reward), "num_trajectories": self.num_trajectories,
            "horizon": self.horizon, "val_fraction": self.val_fraction, "test_fraction": self.test_fraction,
            "snippet_length": self.snippet_length, "num_pairs": self.num_pairs, "temperature": self.temperature,
            "flip_rate": self.flip_rate, "ties": self.ties, "seed": self.seed,
        }
        return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]

    def build(self) -> tuple[TrajectorySet, PreferencePairs, torch.Tensor]:
        """Load the generated set from the cache, or roll out, label, and cache it."""
        cache_path = Path(self.cache_dir) / f"{self.env_id}-{self.cache_key()}.npz" if self.cache_dir else None
        if cache_path is not None and cache_path.is_file():
            trajectories, pairs, split = load_preferences_npz(cache_path)
            assert split is not None  # we always write it
            return trajectories, pairs, split
        obs, env_reward = random_rollouts(self.env_id, self.num_trajectories, self.horizon, self.seed)
        trajectories = TrajectorySet.from_padded(
            obs[..., self.features], true_rewards=self.true_reward(obs, env_reward), feature_names=self.names
        )
        split = self._planned_split
        all_pairs = sample_pairs_per_split(
            trajectories, split, self.num_pairs, self.snippet_length, self.temperature, self.flip_rate, self.ties,
            torch.Generator().manual_seed(self.seed),
        )
        if cache_path is not None:
            save_preferences_npz(cache_path, trajectories, all_pairs, split)
        return trajectories, all_pairs, split


class NpzPreferenceDataModule(PreferenceDataModule):
    """Preferences read from one ``.npz`` file (the format in :mod:`ddt_lightning.data.npz`), e.g. human labels.

    Args:
        path: the ``.npz`` file.
        val_fraction: share of trajectories for validation when the file has no ``split`` array.
        test_fraction: share of trajectories for testing when the file has no ``split`` array.
        seed: seed of that random split; pairs whose sides fall in different splits are then dropped.
    """

    def __init__(
        self,
        path: str,
        val_fraction: float = 0.2,
        test_fraction: float = 0.2,
        seed: int = 0,
        batch_size: int = 64,
        eval_batch_size: int = 512,
    ) -> None:
        super().__init__(batch_size=batch_size, eval_batch_size=eval_batch_size)
        self.save_hyperparameters()
        require_fraction(val_fraction, "val_fraction", open_right=True)
        require_fraction(test_fraction, "test_fraction", open_right=True)
        self.path, self.val_fraction, self.test_fraction, self.seed = path, val_fraction, test_fraction, seed
        self._data()  # read and check the file now, so a bad file fails before any training

    def build(self) -> tuple[TrajectorySet, PreferencePairs, torch.Tensor]:
        """Read the file, and split by trajectory unless it says how."""
        trajectories, pairs, split = load_preferences_npz(self.path)
        if split is None:
            split = split_trajectories(trajectories.num_trajectories, self.val_fraction, self.test_fraction, self.seed)
            sides = split[pairs.trajectory]
            pairs = pairs.select(sides[:, 0] == sides[:, 1])
        return trajectories, pairs, split
