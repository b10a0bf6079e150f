"""Preferences over snippets of seeded random-policy rollouts of a gymnasium env (the paper's CartPole setup)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import torch

from ddt_lightning.checks import require, require_int_at_least, require_writable_folder
from ddt_lightning.data.base import PreferenceDataModule
from ddt_lightning.data.npz import load_preferences_npz, save_preferences_npz
from ddt_lightning.data.pairs import check_preference_settings, count_distinct_pairs
from ddt_lightning.data.rewards import CartPoleUprightReward, TrueReward
from ddt_lightning.data.splits import (
    SPLIT_CODES, PreferenceData, check_split_fractions, sample_pairs_per_split, split_trajectories,
)
from ddt_lightning.data.trajectories import TrajectorySet
from ddt_lightning.envs.gym_envs import observation_names, observation_shape
from ddt_lightning.envs.policies import random_rollouts

# The labeller used when none is given, for the environments it was written for; any other env must name one.
DEFAULT_TRUE_REWARDS: dict[str, type[TrueReward]] = {
    "CartPole-v0": CartPoleUprightReward,
    "CartPole-v1": CartPoleUprightReward,
}
# Bump when the generated data would change for the same settings.
_CACHE_VERSION = 2  # 2: true returns summed order-free (ties of non-integer rewards)


def default_true_reward(env_id: str) -> TrueReward:
    """The labeller of ``env_id`` when none is configured; fails for an env without one."""
    require(env_id in DEFAULT_TRUE_REWARDS, "true_reward",
            f"set for {env_id}, which has no default labeller: ddt_lightning.data.EnvReward (the env's own reward) "
            "or a TrueReward subclass of your own", None)
    return DEFAULT_TRUE_REWARDS[env_id]()


class GymPreferenceDataModule(PreferenceDataModule):
    """Preferences over snippets of seeded random-policy rollouts of a gymnasium env (the paper's setup).

    Args:
        env_id: gymnasium id with a Box observation space.
        features: indices of the raw observation the tree sees (CartPole: 0 cart position, 2 pole angle).
        feature_names: names for those features (default: the env's known names, else ``obs_<i>``).
        true_reward: the ground-truth per-step reward that labels preferences; may be left out only for
            CartPole (the paper's :class:`CartPoleUprightReward`), and must be given for any other env:
            :class:`EnvReward` (the env's own reward) or a :class:`TrueReward` subclass of your own.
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
        check_split_fractions(val_fraction, test_fraction)
        check_preference_settings(temperature, flip_rate, ties)
        self.env_observation_shape = observation_shape(env_id)
        obs_size = math.prod(self.env_observation_shape)
        features = list(range(obs_size)) if features is None else list(features)
        require(len(features) >= 1, "features", "a non-empty list of observation indices", features)
        for index in features:
            require(isinstance(index, int) and 0 <= index < obs_size, "features",
                    f"indices in [0, {obs_size}) for {env_id}", features)
        require(len(set(features)) == len(features), "features", "different observation indices", features)
        known = observation_names(env_id, obs_size)
        names = tuple(feature_names) if feature_names is not None else tuple(known[i] for i in features)
        require(len(names) == len(features), "feature_names", f"{len(features)} names, one per feature", list(names))
        self.env_id, self.features, self.names = env_id, features, names
        self._feature_index = torch.tensor(features)
        self.true_reward = true_reward if true_reward is not None else default_true_reward(env_id)
        written_for = self.true_reward.env_ids
        require(written_for is None or env_id in written_for, "true_reward",
                f"a labeller written for {env_id} ({type(self.true_reward).__name__} reads the observations of "
                f"{', '.join(written_for or ())})", self.true_reward)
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

    @property
    def observation_shape(self) -> tuple[int, ...]:
        """Shape of one raw observation of ``env_id``."""
        return self.env_observation_shape

    def observation_features(self, observations: torch.Tensor | np.ndarray) -> torch.Tensor:
        """The selected ``features`` of flattened observations: ``[..., *observation_shape] -> [..., D]`` float32."""
        observations = self._env_observations(observations)
        flat = observations.flatten(start_dim=observations.dim() - len(self.env_observation_shape))
        # index_select with a kept index: a list index builds its index tensor anew on every env step.
        return flat.index_select(-1, self._feature_index).to(torch.float32)

    def true_state_reward(self, states: torch.Tensor) -> torch.Tensor | None:
        """The true reward of feature states ``[..., D]``, when it reads only the selected features (else ``None``).

        The selected features are put back at their raw observation indices; the rest stay 0 and are unread.
        """
        indices = self.true_reward.observation_indices()
        if indices is None or not set(indices) <= set(self.features):
            return None
        raw = states.new_zeros(*states.shape[:-1], math.prod(self.env_observation_shape))
        raw[..., self.features] = states
        return self.true_reward(raw, states.new_zeros(states.shape[:-1]))

    def cache_key(self) -> str:
        """A hash of every setting that changes the generated data."""
        settings = {
            "version": _CACHE_VERSION, "env_id": self.env_id, "features": self.features, "names": self.names,
            # The class path and constructor arguments, not only the repr: that shows the class's bare name and its
            # public attributes, so labellers of the same name, or with private settings, would share a cache file.
            "true_reward": [self.true_reward.class_config(), repr(self.true_reward)],
            "num_trajectories": self.num_trajectories,
            "horizon": self.horizon, "val_fraction": self.val_fraction, "test_fraction": self.test_fraction,
            "snippet_length": self.snippet_length, "num_pairs": self.num_pairs, "temperature": self.temperature,
            "flip_rate": self.flip_rate, "ties": self.ties, "seed": self.seed,
        }
        return hashlib.sha256(json.dumps(settings, sort_keys=True, default=repr).encode()).hexdigest()[:16]

    def build(self) -> PreferenceData:
        """Load the generated set from the cache, or roll out, label, and cache it."""
        cache_path = Path(self.cache_dir) / f"{self.env_id}-{self.cache_key()}.npz" if self.cache_dir else None
        if cache_path is not None and cache_path.is_file():
            trajectories, pairs, split = load_preferences_npz(cache_path)
            assert split is not None  # we always write it
            return PreferenceData(trajectories, pairs, split)
        if cache_path is not None:  # before the rollouts, which a folder that cannot be written would waste
            require_writable_folder(self.cache_dir, "cache_dir")
        obs, env_reward = random_rollouts(self.env_id, self.num_trajectories, self.horizon, self.seed)
        trajectories = TrajectorySet.from_padded(
            obs[..., self.features], true_rewards=self.true_reward(obs, env_reward), feature_names=self.names
        )
        pairs = sample_pairs_per_split(
            trajectories, self._planned_split, self.num_pairs, self.snippet_length, self.temperature, self.flip_rate,
            self.ties, torch.Generator().manual_seed(self.seed),
        )
        data = PreferenceData(trajectories, pairs, self._planned_split)
        if cache_path is not None:
            save_preferences_npz(cache_path, data.trajectories, data.pairs, data.split)
        return data

