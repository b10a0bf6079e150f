"""Whole-batch datasets: one index list in, one gathered batch out, with no per-item collate."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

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


class ChainedBatches(Dataset):
    """Several whole-batch datasets as one: ``dataset[(part, indices)]`` is ``parts[part][indices]``."""

    def __init__(self, parts: Sequence[Dataset]) -> None:
        self.parts = list(parts)

    def __len__(self) -> int:
        return sum(len(part) for part in self.parts)

    def __getitem__(self, key: tuple[int, torch.Tensor]) -> dict[str, torch.Tensor]:
        part, indices = key
        return self.parts[part][indices]


# The samplers below subclass DistributedSampler so that Lightning keeps them as they are under DDP
# (Trainer(use_distributed_sampler=True), the default, replaces any other sampler with a
# DistributedSamplerWrapper, which pads each rank's share with repeated items). They shard by the
# rank and world size they are given, and work unchanged outside a distributed run (rank 0 of 1).


class ShuffledIndexBatches(DistributedSampler):
    """Index batches of one rank's share of a fresh permutation each epoch, seeded by ``(seed, epoch)``.

    Every rank takes the same number of items, ``num_items // num_replicas``, so every rank runs the
    same number of steps (DDP's gradient all-reduce waits for every rank); the fewer than
    ``num_replicas`` items left over differ each epoch.  Rank ``r`` takes items ``r, r + W, ...`` of the
    permutation, so batch ``k`` of all ranks together is one contiguous stretch of it.  Lightning calls
    :meth:`set_epoch` before every epoch, so the order of epoch ``e`` is the same whether or not
    training was interrupted and resumed before it.
    """

    def __init__(self, num_items: int, batch_size: int, seed: int, num_replicas: int = 1, rank: int = 0) -> None:
        super().__init__(range(num_items), num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed,
                         drop_last=True)
        self.num_items, self.batch_size = num_items, batch_size

    def __iter__(self) -> Iterator[torch.Tensor]:
        generator = torch.Generator().manual_seed((self.seed * 1_000_003 + self.epoch) % 2**63)
        order = torch.randperm(self.num_items, generator=generator)
        share = order[self.rank: self._per_rank() * self.num_replicas: self.num_replicas]
        # An empty share splits into one empty tensor: no batch at all, as __len__ says.
        yield from share.split(self.batch_size) if share.numel() else ()

    def __len__(self) -> int:
        return math.ceil(self._per_rank() / self.batch_size)

    def _per_rank(self) -> int:
        return self.num_items // self.num_replicas


class EvalIndexBatches(DistributedSampler):
    """``(part, indices)`` batches of one rank's share of each part of a :class:`ChainedBatches`, in order.

    Rank ``r`` takes items ``r, r + W, ...`` of each part, in batches of ``batch_size`` (the last one
    smaller), so every item is seen exactly once over all ranks.  A rank whose share needs fewer
    batches than the largest share ends the part with empty batches: every rank runs the same number
    of steps, because DDP's forward may broadcast buffers, a collective that every rank must join.
    """

    def __init__(self, dataset: ChainedBatches, batch_size: int, num_replicas: int = 1, rank: int = 0) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=False)
        self.part_sizes = [len(part) for part in dataset.parts]
        self.batch_size = batch_size

    def __iter__(self) -> Iterator[tuple[int, torch.Tensor]]:
        for part, size in enumerate(self.part_sizes):
            share = torch.arange(size)[self.rank:: self.num_replicas]
            batches = list(share.split(self.batch_size)) if share.numel() else []
            batches += [share[:0]] * (self._num_batches(size) - len(batches))
            for indices in batches:
                yield part, indices

    def __len__(self) -> int:
        return sum(self._num_batches(size) for size in self.part_sizes)

    def _num_batches(self, size: int) -> int:
        # The batches of the largest share, ceil(size / W) items.
        return math.ceil(math.ceil(size / self.num_replicas) / self.batch_size)


def train_loader(pairs: Dataset, batch_size: int, seed: int, num_replicas: int = 1, rank: int = 0) -> DataLoader:
    """Shuffled whole batches of one rank's share of ``pairs`` (see :class:`ShuffledIndexBatches`)."""
    sampler = ShuffledIndexBatches(len(pairs), batch_size, seed, num_replicas, rank)
    return DataLoader(pairs, batch_size=None, sampler=sampler)


def eval_loader(parts: Sequence[Dataset], batch_size: int, num_replicas: int = 1, rank: int = 0) -> DataLoader:
    """One loader over one rank's share of each dataset in turn, in order (see :class:`EvalIndexBatches`)."""
    dataset = ChainedBatches(parts)
    return DataLoader(dataset, batch_size=None, sampler=EvalIndexBatches(dataset, batch_size, num_replicas, rank))
