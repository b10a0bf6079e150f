"""How many labels each round asks for: an explicit list, or a total split over the rounds by a schedule.

The schedules are imitation's ``query_schedule``: after round 0's initial share, the rest is split over rounds
``1..N-1`` in proportion to ``f(t)`` at ``t`` evenly spaced from 0 (round 1) to 1 (round N-1): ``1`` (constant),
``1 / (1 + t)`` (hyperbolic) or ``1 / (1 + t^2)`` (inverse_quadratic), rounded so that the budgets sum to the total
exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ddt_lightning.checks import require, require_choice, require_int_at_least

SCHEDULES = ("constant", "hyperbolic", "inverse_quadratic")


def schedule_weight(schedule: str, t: float) -> float:
    """The schedule's weight ``f(t)`` at ``t`` in [0, 1] (0: the first round after round 0, 1: the last)."""
    return {"constant": 1.0, "hyperbolic": 1.0 / (1 + t), "inverse_quadratic": 1.0 / (1 + t * t)}[schedule]


def round_budgets(rounds: int, total: int | None = None, initial_share: float | None = None,
                  schedule: str = "constant", per_round: int | Sequence[int] | None = None) -> list[int]:
    """The label budget of each of ``rounds`` rounds.

    ``per_round``: one number for every round, or a list of one per round. Otherwise ``total`` labels, of which
    round 0 takes ``initial_share`` (default: an equal share, ``1 / rounds``), and the rest follow ``schedule``.

    Raises:
        ConfigError: for rounds < 1, a negative budget, a list of the wrong length, or a share outside [0, 1].
    """
    require_int_at_least(rounds, "rounds", 1)
    if per_round is not None:
        require(isinstance(per_round, (int, list, tuple)) and not isinstance(per_round, bool), "labels.per_round",
                "a whole number or a list of them", per_round)
        budgets = [per_round] * rounds if isinstance(per_round, int) else list(per_round)
        require(len(budgets) == rounds, "labels.per_round", f"one number or a list of {rounds} (one per round)",
                budgets)
        for budget in budgets:
            require(isinstance(budget, int) and not isinstance(budget, bool) and budget >= 0, "labels.per_round",
                    "whole numbers >= 0", budgets)
        return budgets
    require(total is not None, "labels", "per_round or total", None)
    require(isinstance(total, int) and not isinstance(total, bool) and total >= 0, "labels.total", "an integer >= 0",
            total)
    require_choice(schedule, "labels.schedule", SCHEDULES)
    share = 1.0 / rounds if initial_share is None else initial_share
    require(isinstance(share, (int, float)) and 0 <= share <= 1, "labels.initial_share", "a number in [0, 1]",
            share)
    if rounds == 1:
        return [total]
    first = round(share * total)
    rest = rounds - 1
    weights = [schedule_weight(schedule, index / (rest - 1) if rest > 1 else 0.0) for index in range(rest)]
    exact = [(total - first) * weight / sum(weights) for weight in weights]
    budgets = [math.floor(value) for value in exact]
    # Largest remainders get the labels that rounding down left over, earlier rounds first on equal remainders.
    for index in sorted(range(len(exact)), key=lambda i: (budgets[i] - exact[i], i))[: total - first - sum(budgets)]:
        budgets[index] += 1
    return [first, *budgets]
