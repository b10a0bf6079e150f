"""The store's answers as the project's ``.npz``: each side of each pair its own snippet trajectory, a ``split``
over the labelled pairs, "equal" as 0.5, skips left out, several labellers' answers averaged into a soft label."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ddt_lightning.checks import require
from ddt_lightning.data.npz import save_preferences_npz
from ddt_lightning.data.splits import split_trajectories
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.label.store import LabelStore, StoredPair, mean_labels_by_pair


@dataclass(frozen=True)
class Agreement:
    """How far labellers agree on the pairs that more than one answered (skips left out)."""

    pairs_with_several: int
    unanimous_share: float | None
    pairwise_share: float | None

    def line(self) -> str:
        """One line for the console."""
        if not self.pairs_with_several:
            return "agreement: no pair was answered by more than one labeller"
        return (f"agreement over the {self.pairs_with_several} pairs answered by several labellers: "
                f"{self.unanimous_share:.0%} unanimous, {self.pairwise_share:.0%} of labeller pairs agree")


def snippet_trajectories(pool: TrajectorySet, pairs: list[StoredPair]) -> tuple[TrajectorySet, PreferencePairs]:
    """Every side of every pair as a trajectory of its own (sides ``2i`` and ``2i + 1``), with placeholder labels."""
    sides = [side for pair in pairs for side in pair.sides]
    trajectory = torch.tensor([side[0] for side in sides])
    start = torch.tensor([side[1] for side in sides])
    length = torch.tensor([side[2] for side in sides])
    horizon = int(length.max())
    state_ids, _ = pool.snippet_steps(trajectory, start, length, horizon)
    states = pool.states[state_ids]
    rewards = pool.snippet_true_rewards(trajectory, start, length, horizon) if pool.true_rewards is not None else None
    snippets = TrajectorySet.from_padded(states, length, rewards, pool.feature_names)
    count = len(pairs)
    index = torch.arange(2 * count).reshape(count, 2)
    placeholder = torch.full((count,), 0.5)
    return snippets, PreferencePairs(index, torch.zeros_like(index), length.reshape(count, 2), placeholder)


def write_labels(path: str | Path, pool: TrajectorySet, pairs: list[StoredPair], labels: list[float],
                 val_fraction: float, test_fraction: float, seed: int = 0) -> int:
    """Write labelled pairs (NaN labels left out) as a ``.npz`` with a split over the pairs; returns the pairs kept.

    Raises:
        ConfigError: when too few pairs are labelled for a train, a val and a test split.
    """
    keep = [i for i, label in enumerate(labels) if not np.isnan(label)]
    kept = [pairs[i] for i in keep]
    require(len(kept) >= 3, "the labelled pairs", "at least 3 (one each for train, val and test)", len(kept))
    snippets, placeholder = snippet_trajectories(pool, kept)
    pair_split = split_trajectories(len(kept), val_fraction, test_fraction, seed)
    labelled = PreferencePairs(placeholder.trajectory, placeholder.start, placeholder.length,
                               torch.tensor([labels[i] for i in keep], dtype=torch.float32))
    save_preferences_npz(path, snippets, labelled, pair_split.repeat_interleave(2))
    return len(kept)


def mean_labels(store: LabelStore, pairs: list[StoredPair]) -> tuple[list[float], Agreement]:
    """Each pair's label averaged over its labellers' answers (NaN: none but skips), and their agreement."""
    rows = store.answers()
    means = mean_labels_by_pair(rows)
    labels = [means.get(p.id, float("nan")) for p in pairs]
    answers: dict[int, list[str]] = {}
    for pair, _, answer, label in rows:
        if label is not None:
            answers.setdefault(pair, []).append(answer)
    several = [given for given in answers.values() if len(given) > 1]
    if not several:
        return labels, Agreement(0, None, None)
    unanimous = sum(len(set(given)) == 1 for given in several) / len(several)
    agree = total = 0
    for given in several:
        for i in range(len(given)):
            for j in range(i + 1, len(given)):
                total += 1
                agree += given[i] == given[j]
    return labels, Agreement(len(several), unanimous, agree / total)


def export_store(store: LabelStore, path: str | Path, seed: int | None = None) -> tuple[int, Agreement]:
    """Write the store's answers to ``path``, split with ``seed`` (default: the store's own); returns the pairs
    written and the labellers' agreement."""
    pairs = store.pairs()
    labels, agreement = mean_labels(store, pairs)
    val_fraction = float(store.meta("val_fraction") or 0.2)
    test_fraction = float(store.meta("test_fraction") or 0.2)
    seed = int(store.meta("seed") or 0) if seed is None else seed
    return write_labels(path, store.pool, pairs, labels, val_fraction, test_fraction, seed), agreement
