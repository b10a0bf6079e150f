"""What the student tree is trained to match of the teacher, and the Adam loop that trains it.

A :class:`DistillObjective` reads the teacher once, without gradients (:meth:`~DistillObjective.prepare`), then
scores the student on a batch of training items (:meth:`~DistillObjective.loss`). Two are offered:

- :class:`RewardRegression`: the MSE between the student's and the teacher's per-state rewards, each standardised
  over the training states (items are states);
- :class:`TeacherPreferences`: the Bradley-Terry loss on the training pairs, labelled by the teacher's own
  preference ``sigmoid((R_a - R_b) / temperature)`` of its snippet returns (items are pairs).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch

from ddt_lightning.checks import require, require_positive
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.distill.config import FitSettings
from ddt_lightning.preference import bradley_terry_loss, snippet_returns
from ddt_lightning.reward_nets import RewardNet
from ddt_lightning.tree import SoftDecisionTree

# Keeps a constant batch's standardisation finite (its standardised rewards are then 0, not NaN).
_MIN_STD = 1e-8


@dataclass(frozen=True)
class TrainingData:
    """The training split as the objectives read it.

    Attributes:
        states: ``[S, D]`` every state of the data module, flattened (the ids below index it).
        state_ids: ``[N]`` the training states (every valid step of every training trajectory).
        pair_steps: ``[M, 2, L]`` state ids of both snippets of each training pair.
        pair_mask: ``[M, 2, L]`` which of those steps are real (snippets may be shorter than ``L``).
    """

    states: torch.Tensor
    state_ids: torch.Tensor
    pair_steps: torch.Tensor
    pair_mask: torch.Tensor

    @classmethod
    def of(cls, trajectories: TrajectorySet, state_ids: torch.Tensor, pairs: PreferencePairs) -> TrainingData:
        """The training states ``state_ids`` and pairs ``pairs`` of ``trajectories``."""
        steps, mask = trajectories.snippet_steps(pairs.trajectory, pairs.start, pairs.length, pairs.max_length)
        return cls(trajectories.states.flatten(1), state_ids, steps, mask)


class DistillObjective:
    """A rule for what the student matches of the teacher over the training data.

    :meth:`prepare` reads the teacher once and returns how many items (states, pairs) batches draw from;
    :meth:`loss` is the student's differentiable loss on some of them, which needs ``min_batch_items`` of them.
    """

    min_batch_items: int = 1

    def prepare(self, teacher: RewardNet, student: SoftDecisionTree, data: TrainingData) -> int:
        """Read the teacher's targets over ``data`` (no gradients); returns the number of items."""
        raise NotImplementedError(f"{type(self).__name__} must implement prepare(teacher, student, data)")

    def loss(self, student: SoftDecisionTree, items: torch.Tensor | None) -> torch.Tensor:
        """The student's loss on the items ``[B]`` (``None``: every item), a scalar."""
        raise NotImplementedError(f"{type(self).__name__} must implement loss(student, items)")


def standardise(values: torch.Tensor) -> torch.Tensor:
    """``(values - mean) / std`` over all entries (population std): ``[N] -> [N]``."""
    return (values - values.mean()) / values.std(correction=0).clamp_min(_MIN_STD)


class RewardRegression(DistillObjective):
    """MSE between the student's and the teacher's rewards of the training states, each standardised.

    The teacher's rewards are standardised over every training state, the student's over the batch (every training
    state in a full batch). Standardising both makes the loss blind to the scale and offset that a tree's bounded
    rewards cannot copy: for a full batch it is ``2 (1 - rho)``, with ``rho`` their Pearson correlation.
    """

    min_batch_items = 2  # one state standardises to 0 whatever the student says: no gradient

    def prepare(self, teacher: RewardNet, student: SoftDecisionTree, data: TrainingData) -> int:
        """Standardise the teacher's rewards of the training states."""
        self._states = data.states[data.state_ids]
        with torch.no_grad():
            self._targets = standardise(teacher(self._states).double()).float()
        return int(data.state_ids.numel())

    def loss(self, student: SoftDecisionTree, items: torch.Tensor | None) -> torch.Tensor:
        """Mean squared difference of the standardised rewards of the batch's states."""
        states, targets = (self._states, self._targets) if items is None else (self._states[items],
                                                                                self._targets[items])
        return (standardise(student(states)) - targets).square().mean()


class TeacherPreferences(DistillObjective):
    """The Bradley-Terry loss on the training pairs, labelled by the teacher: ``sigmoid((R_a - R_b) / temperature)``.

    ``R`` is the teacher's snippet return. The temperature sets how sure the labels are: ``None`` (auto) takes the
    span of the teacher's rewards over the training states over the span of the student's class values, so a tree
    whose rewards are an affine copy of the teacher's would match every label exactly. ``hard`` labels are 1, 0
    (0.5 for an exact tie) instead.

    Args:
        temperature: the labels' temperature (> 0), or ``None`` for the span ratio above.
        hard: label each pair by the teacher's order alone.
    """

    def __init__(self, temperature: float | None = None, hard: bool = False) -> None:
        if temperature is not None:
            require_positive(temperature, "objective.temperature")
        require(isinstance(hard, bool), "objective.hard", "true or false", hard)
        self.temperature = temperature
        self.hard = hard
        #: After :meth:`prepare`: the temperature used (``None`` for hard labels) and each training pair's label.
        self.used_temperature: float | None = None
        self.labels: torch.Tensor | None = None

    def prepare(self, teacher: RewardNet, student: SoftDecisionTree, data: TrainingData) -> int:
        """Label the training pairs by the teacher's snippet returns."""
        self._states, self._steps, self._mask = data.states, data.pair_steps, data.pair_mask
        # Snippets overlap: each distinct state is scored once, then the snippets' steps gather from those.
        self._all = distinct, index = torch.unique(self._steps, return_inverse=True)
        with torch.no_grad():
            teacher_rewards = teacher(data.states[data.state_ids])
            returns = snippet_returns(teacher(data.states[distinct])[index], data.pair_mask)
        difference = returns[:, 0] - returns[:, 1]
        if self.hard:
            self.labels = (torch.sign(difference) + 1) / 2
        else:
            temperature = self.temperature
            if temperature is None:
                span = float(teacher_rewards.max() - teacher_rewards.min())
                values = student.class_values
                temperature = max(span, _MIN_STD) / float(values.max() - values.min())
            self.used_temperature = temperature
            self.labels = torch.sigmoid(difference / temperature)
        return int(self.labels.numel())

    def loss(self, student: SoftDecisionTree, items: torch.Tensor | None) -> torch.Tensor:
        """Bradley-Terry loss of the student's snippet returns against the teacher's labels."""
        if items is None:
            (distinct, index), mask, labels = self._all, self._mask, self.labels
        else:
            (distinct, index), mask, labels = (torch.unique(self._steps[items], return_inverse=True),
                                               self._mask[items], self.labels[items])
        returns = snippet_returns(student(self._states[distinct])[index], mask)
        return bradley_terry_loss(returns[:, 0], returns[:, 1], labels)


def batches(num_items: int, batch_size: int | None, generator: torch.Generator,
            min_size: int = 1) -> Iterator[torch.Tensor | None]:
    """Endless batches of item ids: ``None`` (every item) when ``batch_size`` is ``None`` or covers them all,
    else the items in a fresh random order each pass, ``batch_size`` at a time (the last of a pass may be short; one
    shorter than ``min_size`` joins the batch before it)."""
    while True:
        if batch_size is None or batch_size >= num_items:
            yield None
            continue
        drawn = list(torch.randperm(num_items, generator=generator).split(batch_size))
        if len(drawn) > 1 and drawn[-1].numel() < min_size:
            drawn[-2:] = [torch.cat(drawn[-2:])]
        yield from drawn


def fit_student(student: SoftDecisionTree, objective: DistillObjective, num_items: int, settings: FitSettings,
                generator: torch.Generator, between_steps: Callable[[], None] = lambda: None) -> dict[str, float]:
    """Train ``student`` on a prepared objective for ``settings.steps`` Adam steps on ``settings.threads`` threads;
    its final full-batch loss and the seconds the steps took. ``between_steps`` runs before each step (a Ctrl-C
    check stops there)."""
    previous_threads = torch.get_num_threads()
    # Small batches run fastest on one thread: each multi-threaded op waits for its threads (docs/performance.md).
    torch.set_num_threads(settings.threads or previous_threads)
    try:
        started = time.perf_counter()
        optimizer = torch.optim.Adam(student.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
        student.train()
        drawn = batches(num_items, settings.batch_size, generator, objective.min_batch_items)
        for _ in range(settings.steps):
            between_steps()
            optimizer.zero_grad(set_to_none=True)
            loss = objective.loss(student, next(drawn))
            loss.backward()
            optimizer.step()
        seconds = time.perf_counter() - started
        student.eval()
        with torch.no_grad():
            final = float(objective.loss(student, None))
    finally:
        torch.set_num_threads(previous_threads)
    return {"loss": final, "seconds": seconds}
