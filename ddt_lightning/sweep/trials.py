"""A study's trials as the sweep reads them: counted by state, and ranked best first by the objective (or, with
several objectives, the Pareto front first)."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

from optuna.trial import FrozenTrial, TrialState

from ddt_lightning.sweep.config import Objective

TIE_BREAK_ATTR = "tie_break_value"  # user attr: the tie-break metric at the trial's best epoch
EPIC_ATTR = "epic_distance"  # user attr (several objectives): the best checkpoint's EPIC distance
# The trials the budget (``n_trials``) counts; a FAIL trial does not count, since a dead worker's trial is retried.
FINISHED_STATES = (TrialState.COMPLETE, TrialState.PRUNED)


@dataclass(frozen=True)
class TrialCounts:
    """How many of a study's trials are in each state."""

    by_state: dict[TrialState, int]

    def __getitem__(self, state: TrialState) -> int:
        return self.by_state[state]

    @property
    def finished(self) -> int:
        """COMPLETE and PRUNED trials: the ones the budget counts."""
        return sum(self.by_state[state] for state in FINISHED_STATES)

    @property
    def asked(self) -> int:
        """Trials ever started: every ask turns one trial from absent or WAITING into RUNNING."""
        return sum(self.by_state.values()) - self.by_state[TrialState.WAITING]

    def tally(self) -> str:
        """The states that have trials, e.g. ``"3 COMPLETE, 1 PRUNED"``."""
        return ", ".join(f"{count} {state.name}" for state, count in sorted(
            self.by_state.items(), key=lambda item: item[0].name) if count)


def count_trials(trials: list[FrozenTrial]) -> TrialCounts:
    """``trials`` (one ``study.get_trials`` read) counted in every state, zero where none."""
    counts = dict.fromkeys(TrialState, 0)
    for trial in trials:
        counts[trial.state] += 1
    return TrialCounts(counts)


def rank_trials(trials: list[FrozenTrial], objective: Objective) -> list[FrozenTrial]:
    """COMPLETE trials best first (value, then tie-break, then number); then all others by number."""
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    rest = [t for t in trials if t.state != TrialState.COMPLETE]
    complete.sort(key=lambda t: (*objective.rank_key(t.value, t.user_attrs.get(TIE_BREAK_ATTR)), t.number))
    return complete + sorted(rest, key=lambda t: t.number)


def rank_front_first(trials: list[FrozenTrial], front: Collection[int], objectives: Sequence[Objective]
                     ) -> list[FrozenTrial]:
    """COMPLETE trials, those numbered in ``front`` (the Pareto front) first, each part best first by the objectives
    in order (then number); then all others by number."""
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    rest = [t for t in trials if t.state != TrialState.COMPLETE]
    complete.sort(key=lambda t: (t.number not in front, *(objective.rank_key(value, None)[0] for objective, value
                                                          in zip(objectives, t.values)), t.number))
    return complete + sorted(rest, key=lambda t: t.number)
