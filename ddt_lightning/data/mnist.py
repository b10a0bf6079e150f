"""Preferences over trajectories of MNIST images: gridworld rollouts or random image sequences."""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from ddt_lightning.checks import require, require_choice, require_fraction, require_int_at_least
from ddt_lightning.data.base import PreferenceDataModule
from ddt_lightning.data.pairs import check_preference_settings
from ddt_lightning.data.splits import SPLIT_CODES, PreferenceData, sample_pairs_per_split
from ddt_lightning.data.trajectories import TrajectorySet
from ddt_lightning.envs.mnist_gridworld import MNISTGridworldEnv, check_digits, digit_reward_table
from ddt_lightning.envs.mnist_images import load_mnist
from ddt_lightning.envs.policies import GRIDWORLD_POLICIES, gridworld_rollouts

MODES = ("gridworld", "sequences")
IMAGE_SHAPE = (1, 28, 28)  # one gridworld observation
PIXEL_NAMES = tuple(f"pixel_{row}_{column}" for row in range(28) for column in range(28))


def random_sequences(
    pool_size: int, num_trajectories: int, min_length: int, max_length: int, generator: torch.Generator
) -> list[list[int]]:
    """Random sequences of image ids in ``[0, pool_size)`` with lengths uniform in ``[min_length, max_length]``."""
    lengths = torch.randint(min_length, max_length + 1, (num_trajectories,), generator=generator)
    return [torch.randint(pool_size, (int(n),), generator=generator).tolist() for n in lengths]


def normalise_images(parts: list[torch.Tensor]) -> torch.Tensor:
    """uint8 image batches ``[S_k, 28, 28]`` -> one float32 tensor ``[sum S_k, 1, 28, 28]`` in [0, 1].

    Each part is converted straight into its slice of one preallocated tensor, so no float copy of a
    whole MNIST split exists beside the result.
    """
    states = torch.empty(sum(part.shape[0] for part in parts), 1, *parts[0].shape[1:])
    offset = 0
    for part in parts:
        states[offset: offset + part.shape[0], 0].copy_(part)
        offset += part.shape[0]
    return states.div_(255.0)


class MNISTPreferenceDataModule(PreferenceDataModule):
    """Preferences over trajectories of MNIST images, labelled from the summed digit rewards (the paper's MNIST domain).

    MNIST is read once through torchvision and normalised into one float tensor ``[S, 1, 28, 28]`` holding
    only the chosen digits; trajectories and pairs hold indices into it.  Train and validation
    trajectories use disjoint images of MNIST's train split, test trajectories images of its test split.

    Args:
        root: folder holding (or receiving) ``MNIST/raw``.
        download: download MNIST into ``root`` when missing.
        digits: the digit set.
        digit_rewards: reward of each digit (the identity when None).
        mode: ``"gridworld"`` (rollouts in :class:`MNISTGridworldEnv`) or ``"sequences"`` (random image sequences).
        grid_size: gridworld cells per side.
        max_steps: gridworld step limit (episodes are truncated there).
        policy: gridworld policy, ``"random"`` or ``"epsilon_greedy"`` (toward the terminal cell).
        epsilon: the epsilon-greedy policy's probability of a random move.
        min_length: shortest sequence in ``sequences`` mode.
        max_length: longest sequence in ``sequences`` mode.
        num_train_trajectories: trajectories over the training images.
        num_val_trajectories: trajectories over the validation images.
        num_test_trajectories: trajectories over MNIST test images.
        val_image_fraction: share of MNIST train images held out for validation trajectories.
        snippet_length: steps per snippet; both sides of a pair have this length.
        num_train_pairs: labelled pairs among training trajectories.
        num_val_pairs: pairs among validation trajectories.
        num_test_pairs: pairs among test trajectories.
        temperature: 0 for deterministic labels, else Bradley-Terry sampling at this temperature.
        flip_rate: probability of flipping each label.
        ties: ``"drop"`` tied pairs or keep them as ``"half"``.
        seed: seed of the image split, trajectories and pairs.
    """

    def __init__(
        self,
        root: str = "data",
        download: bool = True,
        digits: list[int] | None = None,
        digit_rewards: dict[int, float] | None = None,
        mode: Literal["gridworld", "sequences"] = "gridworld",
        grid_size: int = 5,
        max_steps: int = 50,
        policy: Literal["random", "epsilon_greedy"] = "epsilon_greedy",
        epsilon: float = 0.5,
        min_length: int = 10,
        max_length: int = 30,
        num_train_trajectories: int = 300,
        num_val_trajectories: int = 100,
        num_test_trajectories: int = 100,
        val_image_fraction: float = 0.2,
        snippet_length: int = 8,
        num_train_pairs: int = 2000,
        num_val_pairs: int = 500,
        num_test_pairs: int = 500,
        temperature: float = 0.0,
        flip_rate: float = 0.0,
        ties: str = "drop",
        seed: int = 0,
        batch_size: int = 64,
        eval_batch_size: int = 256,
    ) -> None:
        super().__init__(batch_size=batch_size, eval_batch_size=eval_batch_size)
        self.save_hyperparameters()
        self.digits = check_digits([0, 1] if digits is None else digits)
        self.reward_table = digit_reward_table(self.digits, digit_rewards)
        require_choice(mode, "mode", MODES)
        require_choice(policy, "policy", GRIDWORLD_POLICIES)
        require_int_at_least(grid_size, "grid_size", 2)
        require_int_at_least(max_steps, "max_steps", 1)
        require_fraction(epsilon, "epsilon")
        require_int_at_least(min_length, "min_length", 1)
        require_int_at_least(max_length, "max_length", min_length)
        require_int_at_least(snippet_length, "snippet_length", 1)
        if mode == "sequences":
            require(snippet_length <= min_length, "snippet_length",
                    f"<= the shortest trajectory (min_length = {min_length})", snippet_length)
        require(isinstance(val_image_fraction, (int, float)) and 0 < val_image_fraction < 1, "val_image_fraction",
                "in (0, 1)", val_image_fraction)
        check_preference_settings(temperature, flip_rate, ties)
        self.num_trajectories = {"train": num_train_trajectories, "val": num_val_trajectories,
                                 "test": num_test_trajectories}
        self.num_pairs = {"train": num_train_pairs, "val": num_val_pairs, "test": num_test_pairs}
        for name in SPLIT_CODES:
            require_int_at_least(self.num_trajectories[name], f"num_{name}_trajectories", 2)
            require_int_at_least(self.num_pairs[name], f"num_{name}_pairs", 1)
        self.root, self.download, self.digit_rewards = root, download, digit_rewards
        self.mode, self.grid_size, self.max_steps = mode, grid_size, max_steps
        self.policy, self.epsilon = policy, epsilon
        self.min_length, self.max_length = min_length, max_length
        self.val_image_fraction, self.snippet_length = val_image_fraction, snippet_length
        self.temperature, self.flip_rate, self.ties, self.seed = temperature, flip_rate, ties, seed
        self._images: dict[str, torch.Tensor] = {}

    @property
    def input_dim(self) -> int:
        """28 * 28 pixels (known without reading any data)."""
        return len(PIXEL_NAMES)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """``pixel_<row>_<column>`` for each pixel."""
        return PIXEL_NAMES

    @property
    def observation_shape(self) -> tuple[int, ...]:
        """The gridworld's observation: one uint8 image ``(1, 28, 28)``."""
        return IMAGE_SHAPE

    def observation_features(self, observations: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Images scaled to [0, 1] as the states are, and flattened: ``[..., 1, 28, 28]`` uint8 -> ``[..., 784]``."""
        observations = self._env_observations(observations)
        lead = observations.shape[:observations.dim() - len(IMAGE_SHAPE)]
        images = normalise_images([observations.reshape(-1, *IMAGE_SHAPE[1:])])
        return images.reshape(*lead, len(PIXEL_NAMES))

    @property
    def image_labels(self) -> torch.Tensor:
        """Digit label of each state image ``[S]``."""
        self._data()
        return self._images["labels"]

    @property
    def state_labels(self) -> torch.Tensor:
        """The digit of each state image ``[S]``, for the per-class diagnostics."""
        return self.image_labels

    @property
    def image_split(self) -> torch.Tensor:
        """Split code of each state image ``[S]``: 0 train, 1 val (MNIST train images), 2 test (MNIST test images)."""
        self._data()
        return self._images["split"]

    @property
    def image_source(self) -> torch.Tensor:
        """Index of each state image ``[S]`` in its MNIST file (train for codes 0 and 1, test for 2)."""
        self._data()
        return self._images["source"]

    def image_pools(self) -> dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Per split: images ``[S_k, 28, 28]`` uint8, labels ``[S_k]`` and indices into the MNIST split file."""
        generator = torch.Generator().manual_seed(self.seed)
        pools = {}
        for train in (True, False):
            images, labels = load_mnist(self.root, train=train, download=self.download)
            source = torch.nonzero(torch.isin(labels, torch.tensor(self.digits))).flatten()
            if train:
                source = source[torch.randperm(source.numel(), generator=generator)]
                num_val = round(self.val_image_fraction * source.numel())
                parts = {"val": source[:num_val].sort().values, "train": source[num_val:].sort().values}
            else:
                parts = {"test": source}
            for name, ids in parts.items():
                mnist_split = "train" if train else "test"
                require(ids.numel() >= 1, f"the {name} image pool",
                        f"non-empty (MNIST {mnist_split} images of digits {list(self.digits)})", 0)
                pools[name] = (images[ids], labels[ids], ids)
        return {name: pools[name] for name in SPLIT_CODES}

    def build(self) -> PreferenceData:
        """Read the images, make trajectories in each split's image pool, and label pairs within each split."""
        pools = self.image_pools()
        generator = torch.Generator().manual_seed(self.seed)
        episodes, episode_split, offset = [], [], 0
        for name, (images, labels, _) in pools.items():
            split_seed = int(torch.randint(2**31 - 1, (1,), generator=generator))
            if self.mode == "gridworld":
                env = MNISTGridworldEnv(self.grid_size, self.digits, self.digit_rewards, self.max_steps, images,
                                        labels)
                pool_episodes = gridworld_rollouts(env, self.num_trajectories[name], self.policy, self.epsilon,
                                                   split_seed)
            else:
                pool_episodes = random_sequences(labels.numel(), self.num_trajectories[name], self.min_length,
                                                 self.max_length, torch.Generator().manual_seed(split_seed))
            episodes += [[offset + i for i in episode] for episode in pool_episodes]
            episode_split += [SPLIT_CODES[name]] * len(pool_episodes)
            offset += labels.numel()
        image_labels = torch.cat([labels for _, labels, _ in pools.values()])
        self._images = {
            "labels": image_labels,
            "split": torch.cat([torch.full((labels.numel(),), SPLIT_CODES[name])
                                for name, (_, labels, _) in pools.items()]),
            "source": torch.cat([source for _, _, source in pools.values()]),
        }
        states = normalise_images([images for images, _, _ in pools.values()])
        lengths = torch.tensor([len(episode) for episode in episodes])
        state_index = torch.zeros(len(episodes), int(lengths.max()), dtype=torch.long)
        for n, episode in enumerate(episodes):
            state_index[n, : len(episode)] = torch.tensor(episode)
        valid = torch.arange(state_index.shape[1]) < lengths[:, None]
        true_rewards = torch.where(valid, self.reward_table[image_labels[state_index]], 0.0)
        trajectories = TrajectorySet(states, state_index, lengths, true_rewards, PIXEL_NAMES)
        split = torch.tensor(episode_split)
        pairs = sample_pairs_per_split(trajectories, split, self.num_pairs, self.snippet_length, self.temperature,
                                       self.flip_rate, self.ties, generator)
        return PreferenceData(trajectories, pairs, split)
