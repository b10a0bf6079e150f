"""The numbers of a ``policy`` call: each run's result, the aggregates over seeds, and the final table.

Per variant, the seeds' mean true returns give the IQM with its 95% bootstrap CI and the % of the true-reward
policy, normalised by the random policy: ``100 * (R - R_rand) / (R_true - R_rand)`` on the IQMs.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ddt_lightning.metrics import finite_or_none
from ddt_lightning.policy.evaluation import Evaluation
from ddt_lightning.policy.stats import bootstrap_ci, iqm, percent_of_true, probability_of_improvement

RANDOM = "random"  # the row of the random policy: the floor


@dataclass(frozen=True)
class RunResult:
    """Every number of one run, and where its policy zip is."""

    variant: str
    seed: int
    run_id: str
    evaluation: Evaluation
    timesteps: tuple[int, ...]
    true_returns: tuple[float, ...]
    policy_path: str
    seconds: float
    env_steps_per_s: float

    def to_dict(self) -> dict[str, Any]:
        """The numbers as JSON values (the child run's ``policy/result.json``)."""
        return {"variant": self.variant, "seed": self.seed, "run_id": self.run_id,
                "eval": self.evaluation.to_dict(),
                "curve": {"timesteps": list(self.timesteps), "true_return": list(self.true_returns)},
                "seconds": self.seconds, "env_steps_per_s": self.env_steps_per_s}

    @classmethod
    def from_dict(cls, values: dict[str, Any], policy_path: str = "") -> RunResult:
        """Back from :meth:`to_dict`."""
        return cls(values["variant"], values["seed"], values["run_id"], Evaluation.from_dict(values["eval"]),
                   tuple(values["curve"]["timesteps"]), tuple(values["curve"]["true_return"]), policy_path,
                   values["seconds"], values["env_steps_per_s"])


@dataclass(frozen=True)
class Aggregate:
    """One variant over its seeds: the IQM of the true return with its 95% CI, the % of the true-reward policy, the
    IQM of the learned return and the mean out-of-range share."""

    iqm: float
    ci_low: float
    ci_high: float
    pct_true: float | None
    learned_iqm: float
    out_of_range_share: float
    seeds: int

    def to_dict(self) -> dict[str, Any]:
        """As JSON values."""
        return {"iqm": self.iqm, "ci_low": self.ci_low, "ci_high": self.ci_high, "pct_true": self.pct_true,
                "learned_iqm": self.learned_iqm, "out_of_range_share": self.out_of_range_share, "seeds": self.seeds}


def _over_seeds(evaluations: Sequence[Evaluation]) -> tuple[float, float, float, float, float]:
    returns = [e.true_return_mean for e in evaluations]
    low, high = bootstrap_ci(returns)
    return (iqm(returns), low, high, iqm([e.learned_return_mean for e in evaluations]),
            float(np.mean([e.out_of_range_share for e in evaluations])))


def aggregate(by_variant: dict[str, Sequence[Evaluation]], random: Sequence[Evaluation]) -> dict[str, Aggregate]:
    """Per variant (and the random policy, as ``"random"``) the aggregates over seeds.

    ``pct_true`` needs the ``true`` variant and the random floor; otherwise (and where the true-reward policy does
    no better than random) it is ``None``.
    """
    rows = {name: _over_seeds(evaluations) for name, evaluations in by_variant.items() if evaluations}
    if random:
        rows[RANDOM] = _over_seeds(random)
    reference = rows.get("true")
    floor = rows.get(RANDOM)
    result = {}
    for name, (point, low, high, learned, outside) in rows.items():
        pct = None
        if reference is not None and floor is not None:
            pct = finite_or_none(percent_of_true(point, reference[0], floor[0]))
        count = len(random) if name == RANDOM else len(by_variant[name])
        result[name] = Aggregate(point, low, high, pct, learned, outside, count)
    return result


def soft_beats_hard(by_variant: dict[str, Sequence[Evaluation]]) -> float | None:
    """P(soft > hard) over pairs of seeds' mean true returns, when both variants ran."""
    soft, hard = by_variant.get("soft"), by_variant.get("hard")
    if not soft or not hard:
        return None
    return probability_of_improvement([e.true_return_mean for e in soft], [e.true_return_mean for e in hard])


def aggregate_metrics(aggregates: dict[str, Aggregate], p_soft_beats_hard: float | None) -> dict[str, float]:
    """``agg/<variant>/{iqm,ci_low,ci_high,pct_true}`` (and ``agg/p_soft_beats_hard``) for the parent run."""
    metrics = {}
    for name, row in aggregates.items():
        for key in ("iqm", "ci_low", "ci_high", "pct_true", "learned_iqm", "out_of_range_share"):
            value = getattr(row, key)
            if value is not None:
                metrics[f"agg/{name}/{key}"] = float(value)
    if p_soft_beats_hard is not None:
        metrics["agg/p_soft_beats_hard"] = p_soft_beats_hard
    return metrics


def format_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A plain-text table, first column left-aligned, the others right-aligned."""
    rows = [list(header), *[list(row) for row in rows]]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths)))
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def summary_table(aggregates: dict[str, Aggregate], p_soft_beats_hard: float | None = None) -> str:
    """Per variant: IQM of the true return [95% CI], % of true, learned return IQM, out-of-range share, seeds."""
    rows = []
    for name, row in aggregates.items():
        rows.append([name, f"{row.iqm:.1f} [{row.ci_low:.1f}, {row.ci_high:.1f}]",
                     "-" if row.pct_true is None else f"{row.pct_true:.1f}", f"{row.learned_iqm:.1f}",
                     f"{100 * row.out_of_range_share:.1f}%", str(row.seeds)])
    table = format_table(["variant", "IQM true return [95% CI]", "% of true", "learned return", "out of range",
                          "seeds"], rows)
    if p_soft_beats_hard is not None:
        table += f"\nP(soft beats hard) = {p_soft_beats_hard:.2f}"
    return table
