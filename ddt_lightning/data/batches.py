"""Whole-batch datasets: one index list in, one gathered batch out, with no per-item collate."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import torch
from torch.utils.data import BatchSampler, DataLoader, Dataset, Sampler, SequentialSampler

from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet

# Lightning's rule for batch copies: non-blocking, except to these devices.
_BLOCKING_DEVICE_TYPES = ("cpu", "mps")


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


def move_batch(batch: dict[str, torch.Tensor], device: torch.device | str) -> dict[str, torch.Tensor]:
    """The batch with every tensor on ``device`` (non-blocking where Lightning would be)."""
    non_blocking = torch.device(device).type not in _BLOCKING_DEVICE_TYPES
    return {key: value.to(device, non_blocking=non_blocking) for key, value in batch.items()}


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


class ShuffledIndexBatches(Sampler[torch.Tensor]):
    """Yields index batches of a fresh permutation each epoch, seeded by ``(seed, epoch)``.

    Lightning calls :meth:`set_epoch` before every epoch, so the order of epoch ``e``
    is the same whether or not training was interrupted and resumed before it.
    """

    def __init__(self, num_items: int, batch_size: int, seed: int) -> None:
        self.num_items, self.batch_size, self.seed, self.epoch = num_items, batch_size, seed, 0

    def set_epoch(self, epoch: int) -> None:
        """Select the permutation of ``epoch``."""
        self.epoch = epoch

    def __iter__(self) -> Iterator[torch.Tensor]:
        generator = torch.Generator().manual_seed((self.seed * 1_000_003 + self.epoch) % 2**63)
        yield from torch.randperm(self.num_items, generator=generator).split(self.batch_size)

    def __len__(self) -> int:
        return math.ceil(self.num_items / self.batch_size)


def whole_batch_loader(dataset: Dataset, batch_size: int, shuffle: bool, seed: int = 0) -> DataLoader:
    """A DataLoader that hands the dataset one index batch at a time and passes the result through."""
    if shuffle:
        sampler: Sampler = ShuffledIndexBatches(len(dataset), batch_size, seed)
    else:
        sampler = BatchSampler(SequentialSampler(dataset), batch_size, drop_last=False)
    return DataLoader(dataset, batch_size=None, sampler=sampler)
