"""Whole-batch datasets: one index list in, one gathered batch out, with no per-item collate."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch.utils.data import BatchSampler, DataLoader, Dataset, RandomSampler, SequentialSampler

from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet


class PairBatches(Dataset):
    """Batches of snippet pairs gathered from one :class:`TrajectorySet`.

    ``dataset[indices]`` returns ``{"states": [B, 2, L, *state_shape], "mask": [B, 2, L],
    "labels": [B]}``, with ``L`` the longest snippet in the whole set so every batch has one shape.
    """

    def __init__(self, trajectories: TrajectorySet, pairs: PreferencePairs) -> None:
        self.trajectories = trajectories
        self.pairs = pairs
        self.max_length = pairs.max_length

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, indices: Sequence[int] | torch.Tensor) -> dict[str, torch.Tensor]:
        indices = torch.as_tensor(indices, dtype=torch.long)
        state_ids, mask = self.trajectories.snippet_steps(
            self.pairs.trajectory[indices], self.pairs.start[indices], self.pairs.length[indices], self.max_length
        )
        return {"states": self.trajectories.states[state_ids], "mask": mask, "labels": self.pairs.labels[indices]}


class TrajectoryBatches(Dataset):
    """Batches of whole trajectories: ``{"states": [B, T, *S], "mask": [B, T], "true_returns": [B]}``."""

    def __init__(self, trajectories: TrajectorySet, trajectory_ids: torch.Tensor) -> None:
        self.trajectories = trajectories
        self.trajectory_ids = trajectory_ids
        self.horizon = int(trajectories.lengths[trajectory_ids].max())

    def __len__(self) -> int:
        return self.trajectory_ids.numel()

    def __getitem__(self, indices: Sequence[int] | torch.Tensor) -> dict[str, torch.Tensor]:
        ids = self.trajectory_ids[torch.as_tensor(indices, dtype=torch.long)]
        start = torch.zeros_like(ids)
        lengths = self.trajectories.lengths[ids]
        state_ids, mask = self.trajectories.snippet_steps(ids, start, lengths, self.horizon)
        batch = {"states": self.trajectories.states[state_ids], "mask": mask}
        if self.trajectories.true_rewards is not None:
            batch["true_returns"] = self.trajectories.snippet_true_returns(ids, start, lengths)
        return batch


def whole_batch_loader(dataset: Dataset, batch_size: int, shuffle: bool) -> DataLoader:
    """A DataLoader that hands the dataset a list of indices per batch and passes the result through."""
    sampler = RandomSampler(dataset) if shuffle else SequentialSampler(dataset)
    return DataLoader(dataset, batch_size=None, sampler=BatchSampler(sampler, batch_size, drop_last=False))
