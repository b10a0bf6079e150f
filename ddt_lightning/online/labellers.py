"""Who answers the queries: a small :class:`Labeller` base, and the synthetic labeller that reads the true reward.

A labeller may take as long as it needs (a person's page hands the pairs over and waits); the loop saves the
queries before it asks, so a round that stops while waiting asks again for the same pairs when it resumes.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from ddt_lightning.checks import require
from ddt_lightning.data.pairs import check_preference_settings, label_preferences
from ddt_lightning.data.trajectories import TrajectorySet
from ddt_lightning.online.queries import Queries


class Labeller(ABC):
    """Answers queries: ``label(trajectories, queries) -> labels [M]``.

    A label is the probability that side 0 is preferred: 1, 0, 0.5 for "equally good" (it costs a label like any
    other answer), anything between for a soft answer, and NaN for "can't tell" (skipped: not kept).

    A labeller that waits (for a person) calls ``self.check_interrupt()`` while it waits: the loop sets it to its
    deferred Ctrl-C, which then stops the call there.
    """

    def check_interrupt(self) -> None:
        """Raise ``KeyboardInterrupt`` if a Ctrl-C came (the loop replaces this no-op before each ``label``)."""

    @abstractmethod
    def label(self, trajectories: TrajectorySet, queries: Queries) -> torch.Tensor:
        """The labels ``[M]`` of ``queries`` over ``trajectories``."""

    def start_round(self, round_index: int) -> None:
        """Called before a round's ``label``: a labeller that draws at random reseeds here, so that a resumed
        round's answers are the ones the uninterrupted call would have drawn."""

    def answer_hint(self, parent_run_id: str, tracking_uri: str) -> str | None:
        """The line the call prints once its parent run exists: where a person answers (``None``: nobody does)."""
        return None


class SyntheticLabeller(Labeller):
    """The true reward's answer: the snippet with the higher true return is preferred (ties: 0.5), at once.

    Args:
        temperature: 0 for exact answers, else Bradley-Terry sampling at this temperature.
        flip_rate: probability of flipping each answer (label noise).
        seed: seed of the sampling and flips.
    """

    def __init__(self, temperature: float = 0.0, flip_rate: float = 0.0, seed: int = 0) -> None:
        check_preference_settings(temperature, flip_rate, "half")
        self.temperature, self.flip_rate, self.seed = temperature, flip_rate, seed
        self.generator = torch.Generator().manual_seed(seed)

    def start_round(self, round_index: int) -> None:
        """Draw this round's answers from ``(seed, round)`` alone."""
        self.generator = torch.Generator().manual_seed(self.seed * 1_000_003 + round_index)

    def label(self, trajectories: TrajectorySet, queries: Queries) -> torch.Tensor:
        """Labels from the snippets' true returns."""
        require(trajectories.true_rewards is not None, "labeller", "given trajectories with a known true reward "
                "(SyntheticLabeller)", "trajectories without one")
        returns = trajectories.snippet_true_returns(queries.trajectory, queries.start, queries.length)
        return label_preferences(returns[:, 0], returns[:, 1], self.temperature, self.flip_rate, self.generator)
