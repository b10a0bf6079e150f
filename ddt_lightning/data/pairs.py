"""Sampling snippet pairs within trajectories and labelling them from true returns."""

from __future__ import annotations

from collections.abc import Callable

import torch

from ddt_lightning.checks import require, require_choice, require_fraction, require_int_at_least, require_non_negative
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet

TIE_POLICIES = ("drop", "half")
# Rejection rounds before concluding that too few distinct, non-tied pairs exist.
_MAX_SAMPLING_ROUNDS = 50


def check_preference_settings(temperature: float, flip_rate: float, ties: str) -> None:
    """Validate the labelling settings shared by every preference source."""
    require_non_negative(temperature, "temperature")
    require_fraction(flip_rate, "flip_rate", open_right=True)
    require_choice(ties, "ties", TIE_POLICIES)


def label_preferences(
    returns_a: torch.Tensor,
    returns_b: torch.Tensor,
    temperature: float = 0.0,
    flip_rate: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Simulated preference labels ``P(a preferred)`` from true returns: ``[M], [M] -> [M]``.

    At temperature 0 the label is 1, 0, or 0.5 for a tie.  Above 0 it is drawn from
    the Bradley-Terry model ``Bernoulli(sigmoid((R_a - R_b) / temperature))``, so
    equal returns are a coin flip.  Each label is then flipped with ``flip_rate``.
    """
    difference = (returns_a - returns_b).double()
    if temperature == 0:
        labels = 0.5 * (torch.sign(difference) + 1)
    else:
        probability = torch.sigmoid(difference / temperature)
        labels = torch.bernoulli(probability, generator=generator)
    if flip_rate > 0:
        flip = torch.rand(labels.shape, generator=generator, dtype=torch.float64) < flip_rate
        labels = torch.where(flip, 1 - labels, labels)
    return labels.float()


def count_snippets(lengths: torch.Tensor, snippet_length: int | None) -> int:
    """Number of distinct snippets: whole trajectories when ``snippet_length`` is None."""
    if snippet_length is None:
        return int(lengths.numel())
    return int((lengths - snippet_length + 1).clamp_min(0).sum())


def count_distinct_pairs(lengths: torch.Tensor, snippet_length: int | None) -> int:
    """Number of unordered pairs of two different snippets."""
    n = count_snippets(lengths, snippet_length)
    return n * (n - 1) // 2


def snippet_table(
    trajectories: TrajectorySet, trajectory_ids: torch.Tensor, snippet_length: int | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every snippet of the trajectories as ``(trajectory, start, length)`` vectors; whole trajectories for ``None``."""
    lengths = trajectories.lengths[trajectory_ids]
    if snippet_length is None:
        return trajectory_ids, torch.zeros_like(lengths), lengths
    starts_per_trajectory = (lengths - snippet_length + 1).clamp_min(0)
    snippet_trajectory = torch.repeat_interleave(trajectory_ids, starts_per_trajectory)
    first_snippet = torch.cumsum(starts_per_trajectory, 0) - starts_per_trajectory
    snippet_start = torch.arange(snippet_trajectory.numel()) - torch.repeat_interleave(
        first_snippet, starts_per_trajectory
    )
    return snippet_trajectory, snippet_start, torch.full_like(snippet_start, snippet_length)


def sample_preference_pairs(
    trajectories: TrajectorySet,
    trajectory_ids: torch.Tensor,
    num_pairs: int,
    snippet_length: int | None,
    temperature: float = 0.0,
    flip_rate: float = 0.0,
    ties: str = "drop",
    generator: torch.Generator | None = None,
    split_name: str = "train",
) -> PreferencePairs:
    """Sample ``num_pairs`` distinct snippet pairs among ``trajectory_ids`` and label them.

    Each snippet lies inside one trajectory (one episode), so no snippet crosses an
    episode boundary.  ``snippet_length=None`` compares whole trajectories.  With
    ``ties="drop"`` tied pairs are discarded and more are drawn until ``num_pairs``
    remain; with ``"half"`` they are kept with label 0.5.

    Raises:
        ValueError: if fewer than ``num_pairs`` distinct (non-tied, with ``drop``) pairs exist.
    """
    require_int_at_least(num_pairs, f"num_{split_name}_pairs", 1)
    check_preference_settings(temperature, flip_rate, ties)
    lengths = trajectories.lengths[trajectory_ids]
    if snippet_length is not None:
        shortest = int(lengths.min())
        require(
            snippet_length <= shortest, "snippet_length",
            f"<= the shortest {split_name} trajectory ({shortest} steps)", snippet_length,
        )
    distinct = count_distinct_pairs(lengths, snippet_length)
    require(
        num_pairs <= distinct, f"num_{split_name}_pairs",
        f"<= the {distinct} distinct snippet pairs of the {split_name} split", num_pairs,
    )
    snippet_trajectory, snippet_start, snippet_len = snippet_table(trajectories, trajectory_ids, snippet_length)
    num_snippets = snippet_trajectory.numel()
    snippet_returns = (
        trajectories.snippet_true_returns(snippet_trajectory, snippet_start, snippet_len)
        if trajectories.true_rewards is not None else None
    )
    require(snippet_returns is not None, "true_rewards", "known to label generated pairs", None)

    def label(first: torch.Tensor, second: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        labels = label_preferences(snippet_returns[first], snippet_returns[second], temperature, flip_rate, generator)
        keep = snippet_returns[first] != snippet_returns[second] if ties == "drop" else torch.ones_like(first).bool()
        return keep, labels

    sides, labels = draw_distinct_pairs(num_snippets, num_pairs, generator, label)
    require(
        sides.shape[0] == num_pairs, f"num_{split_name}_pairs",
        f"<= the {sides.shape[0]} distinct non-tied snippet pairs found in the {split_name} split "
        "(lower it, or set ties: half)", num_pairs,
    )
    return PreferencePairs(
        trajectory=snippet_trajectory[sides],
        start=snippet_start[sides],
        length=snippet_len[sides],
        labels=labels,
    )


Labelling = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def draw_distinct_pairs(num_snippets: int, num_pairs: int, generator: torch.Generator | None,
                        label: Labelling | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Up to ``num_pairs`` distinct unordered pairs of two different snippets, drawn uniformly: ``sides [P, 2]``.

    Draws go on until ``num_pairs`` are found or :data:`_MAX_SAMPLING_ROUNDS` rounds pass. ``label(first,
    second)``, called on each draw (it may draw from ``generator`` too), returns which pairs to keep and their labels
    ``[P]``; without it every pair is kept and the labels are ``None``.
    """
    keys = torch.empty(0, dtype=torch.long)
    first_side = torch.empty(0, dtype=torch.long)  # orientation matters for the label
    labels = torch.empty(0)
    for _ in range(_MAX_SAMPLING_ROUNDS):
        wanted = num_pairs - keys.numel()
        if wanted <= 0:
            break
        draws = max(2 * wanted, 64)
        first = torch.randint(num_snippets, (draws,), generator=generator)
        second = torch.randint(num_snippets, (draws,), generator=generator)
        keep = first != second
        drawn_labels = None
        if label is not None:
            labelled_keep, drawn_labels = label(first, second)
            keep &= labelled_keep
        first, second = first[keep], second[keep]
        # Unordered pair key, so (a, b) and (b, a) count as one pair.
        new_keys = torch.minimum(first, second) * num_snippets + torch.maximum(first, second)
        new = first_occurrences(torch.cat((keys, new_keys)))[keys.numel():]
        keys = torch.cat((keys, new_keys[new]))[:num_pairs]
        first_side = torch.cat((first_side, first[new]))[:num_pairs]
        if drawn_labels is not None:
            labels = torch.cat((labels, drawn_labels[keep][new]))[:num_pairs]
    low, high = keys // num_snippets, keys % num_snippets
    sides = torch.stack((first_side, torch.where(first_side == low, high, low)), dim=1)
    return sides, labels if label is not None else None


def first_occurrences(keys: torch.Tensor) -> torch.Tensor:
    """Boolean mask of the first occurrence of each value in ``keys``, in order."""
    unique_keys, inverse = torch.unique(keys, return_inverse=True)
    position = torch.arange(keys.numel())
    first_seen = torch.full((unique_keys.numel(),), keys.numel(), dtype=torch.long)
    first_seen.scatter_reduce_(0, inverse, position, reduce="amin")
    return first_seen[inverse] == position
