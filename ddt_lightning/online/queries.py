"""Queries: snippet pairs that are still to be labelled, proposed from trajectories without looking at any reward."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ddt_lightning.checks import require
from ddt_lightning.data.pairs import count_distinct_pairs, draw_distinct_pairs, snippet_table
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet



@dataclass(frozen=True)
class Queries:
    """Unlabelled snippet pairs into a :class:`TrajectorySet`: ``trajectory``, ``start`` and ``length`` ``[M, 2]``."""

    trajectory: torch.Tensor
    start: torch.Tensor
    length: torch.Tensor

    def __len__(self) -> int:
        return self.trajectory.shape[0]

    def select(self, keep: torch.Tensor) -> Queries:
        """The queries at an index tensor (or boolean mask)."""
        return Queries(self.trajectory[keep], self.start[keep], self.length[keep])

    def with_labels(self, labels: torch.Tensor) -> PreferencePairs:
        """The queries as labelled pairs (``labels [M]``: the probability that side 0 is preferred)."""
        return PreferencePairs(self.trajectory, self.start, self.length, labels.float())

    @classmethod
    def of(cls, pairs: PreferencePairs) -> Queries:
        """The snippet pairs of labelled pairs, labels left out."""
        return cls(pairs.trajectory, pairs.start, pairs.length)


def pair_keys(queries: Queries) -> list[tuple[int, int, int, int]]:
    """Each pair as an unordered key of its two snippets (trajectory, start), so (a, b) and (b, a) match."""
    return [(*min((t0, s0), (t1, s1)), *max((t0, s0), (t1, s1)))
            for (t0, t1), (s0, s1) in zip(queries.trajectory.tolist(), queries.start.tolist())]


def unlabelled(candidates: Queries, labelled: Queries | None) -> torch.Tensor:
    """Boolean mask ``[M]`` of the candidates not among the ``labelled`` pairs (in either order)."""
    if labelled is None or not len(labelled):
        return torch.ones(len(candidates), dtype=torch.bool)
    taken = set(pair_keys(labelled))
    return torch.tensor([key not in taken for key in pair_keys(candidates)], dtype=torch.bool)


def propose_pairs(trajectories: TrajectorySet, trajectory_ids: torch.Tensor, num_pairs: int, snippet_length: int,
                  generator: torch.Generator) -> Queries:
    """``num_pairs`` distinct pairs of two different snippets among ``trajectory_ids``, drawn uniformly.

    No reward is read, so every selection rule sees the same candidates for the same generator state.

    Raises:
        ConfigError: when fewer than ``num_pairs`` such pairs exist.
    """
    snippet_trajectory, snippet_start, snippet_length_ = snippet_table(trajectories, trajectory_ids, snippet_length)
    num_snippets = snippet_trajectory.numel()
    available = count_distinct_pairs(trajectories.lengths[trajectory_ids], snippet_length)
    require(num_pairs <= available, "the candidates (label budget x candidate_factor)",
            f"<= the {available} distinct snippet pairs of the pool", num_pairs)
    sides, _ = draw_distinct_pairs(num_snippets, num_pairs, generator)
    require(sides.shape[0] == num_pairs, "the candidates (label budget x candidate_factor)",
            f"<= the {sides.shape[0]} distinct pairs found", num_pairs)
    return Queries(snippet_trajectory[sides], snippet_start[sides], snippet_length_[sides])
