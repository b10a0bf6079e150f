"""Train/validation/test splits by trajectory, and the labelled data every data module builds."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ddt_lightning.checks import require, require_fraction
from ddt_lightning.data.pairs import sample_preference_pairs
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet

SPLIT_CODES = {"train": 0, "val": 1, "test": 2}


@dataclass(frozen=True)
class PreferenceData:
    """What a data module builds: trajectories, labelled pairs, and the split of each trajectory.

    Every split holds at least one trajectory and one pair, and both sides of a pair lie in one split.

    Attributes:
        trajectories: all trajectories of every split.
        pairs: all labelled pairs of every split.
        split: ``[N]`` long, each trajectory's split code (:data:`SPLIT_CODES`: 0 train, 1 val, 2 test).
    """

    trajectories: TrajectorySet
    pairs: PreferencePairs
    split: torch.Tensor

    def __post_init__(self) -> None:
        num_trajectories = self.trajectories.num_trajectories
        require(tuple(self.split.shape) == (num_trajectories,), "split", f"of shape ({num_trajectories},)",
                tuple(self.split.shape))
        pair_split = self.split[self.pairs.trajectory]
        require(bool((pair_split[:, 0] == pair_split[:, 1]).all()), "pairs",
                "within one split (both sides' trajectories in the same split)", "pairs across splits")
        for name, code in SPLIT_CODES.items():
            require(bool((self.split == code).any()), f"the {name} split", "non-empty (at least one trajectory)",
                    "0 trajectories")
            require(bool((pair_split[:, 0] == code).any()), f"the {name} split", "non-empty (at least one pair)",
                    "0 pairs")

    def split_pairs(self, name: str) -> PreferencePairs:
        """The pairs of one split (``"train"``, ``"val"`` or ``"test"``)."""
        return self.pairs.select(self.split[self.pairs.trajectory[:, 0]] == SPLIT_CODES[name])

    def split_trajectory_ids(self, name: str) -> torch.Tensor:
        """Indices ``[N_split]`` of the trajectories of one split."""
        return torch.nonzero(self.split == SPLIT_CODES[name]).flatten()


def check_split_fractions(val_fraction: float, test_fraction: float) -> None:
    """Require each fraction in [0, 1) and their sum below 1, so that some trajectories are left to train on."""
    require_fraction(val_fraction, "val_fraction", open_right=True)
    require_fraction(test_fraction, "test_fraction", open_right=True)
    require(val_fraction + test_fraction < 1, "test_fraction", f"< 1 - val_fraction ({1 - val_fraction:g}), so that "
            "the train split keeps trajectories,", test_fraction)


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
    return PreferencePairs.concat(pairs)
