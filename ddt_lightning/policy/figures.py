"""The figures of a ``policy`` call: learning curves per variant, the final IQM with its CI, and % optimal per grid.

Each function returns a :class:`~matplotlib.figure.Figure` with constrained layout, so every label lies inside
the figure; the value axes name the metric they show.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from ddt_lightning.checks import require

#: A learning curve of one seed: timesteps ``[T]`` and the true return at each ``[T]``.
Curve = tuple[np.ndarray, np.ndarray]


def _colours(count: int) -> list[str]:
    """One colour per variant, from matplotlib's default cycle (tab10)."""
    return [f"C{index % 10}" for index in range(count)]


def _on_common_steps(curves: Sequence[Curve]) -> tuple[np.ndarray, np.ndarray]:
    """Seeds' curves on one grid of timesteps ``[T]`` -> ``[S, T]``, linearly interpolated.

    The grid is every timestep any seed logged, up to the last one that every seed reached, so no curve is
    extrapolated.
    """
    steps = [np.asarray(timesteps, dtype=np.float64) for timesteps, _ in curves]
    end = min(float(step.max()) for step in steps)
    start = max(float(step.min()) for step in steps)
    grid = np.unique(np.concatenate(steps))
    grid = grid[(grid >= start) & (grid <= end)]
    values = np.stack([np.interp(grid, step, np.asarray(returns, dtype=np.float64))
                       for step, (_, returns) in zip(steps, curves)])
    return grid, values


def learning_curves_figure(curves: Mapping[str, Sequence[Curve]], metric: str = "eval/true_return") -> Figure:
    """True return against timesteps: per variant the median over seeds and the band between its quartiles.

    Args:
        curves: per variant, one ``(timesteps [T], return [T])`` per seed (seeds may log different timesteps).
        metric: the name of the plotted metric, for the value axis.
    """
    require(len(curves) >= 1, "curves", "at least one variant", {})
    figure = Figure(figsize=(6.4, 4.2), layout="constrained")
    axes = figure.subplots()
    for colour, (variant, seeds) in zip(_colours(len(curves)), curves.items()):
        require(len(seeds) >= 1 and all(len(step) >= 1 and len(step) == len(value) for step, value in seeds),
                f"curves[{variant!r}]", "one or more (timesteps, returns) pairs of equal, non-zero length",
                [(len(step), len(value)) for step, value in seeds])
        steps, values = _on_common_steps(seeds)
        low, median, high = np.percentile(values, [25, 50, 75], axis=0)
        axes.plot(steps, median, color=colour, label=f"{variant} ({len(seeds)} seeds)")
        axes.fill_between(steps, low, high, color=colour, alpha=0.2, linewidth=0)
    axes.set_xlabel("timesteps")
    axes.set_ylabel(metric)
    axes.set_title("median and interquartile range over seeds")
    axes.legend(loc="best", fontsize="small")
    axes.grid(alpha=0.3)
    return figure


def final_iqm_figure(rows: Mapping[str, tuple[float, float, float]], metric: str = "eval/true_return_mean",
                     confidence: float = 0.95) -> Figure:
    """The IQM over seeds of the final ``metric`` per variant, with its bootstrap CI as error bars.

    Args:
        rows: per variant, ``(iqm, ci_low, ci_high)``.
        metric: the name of the aggregated metric, for the value axis.
        confidence: the CI's confidence level, for the title.
    """
    require(len(rows) >= 1, "rows", "at least one variant", {})
    names = list(rows)
    iqms, lows, highs = (np.asarray(column, dtype=np.float64) for column in zip(*rows.values()))
    require(bool((lows <= iqms).all() and (iqms <= highs).all()), "rows", "(iqm, ci_low, ci_high) with "
            "ci_low <= iqm <= ci_high", dict(rows))
    figure = Figure(figsize=(max(4.0, 1.1 * len(names) + 2.0), 4.0), layout="constrained")
    axes = figure.subplots()
    positions = np.arange(len(names))
    for position, colour, value, low, high in zip(positions, _colours(len(names)), iqms, lows, highs):
        axes.errorbar([position], [value], yerr=[[value - low], [high - value]], fmt="o", color=colour, capsize=6,
                      markersize=7)
        axes.annotate(f"{value:.4g}", (position, value), xytext=(8, 0), textcoords="offset points", va="center",
                      fontsize="small")
    axes.set_xticks(positions, names)
    axes.set_xlim(-0.6, len(names) - 0.4)
    axes.set_xlabel("reward variant")
    axes.set_ylabel(f"IQM of {metric}")
    axes.set_title(f"IQM over seeds with {100 * confidence:g}% bootstrap CI")
    axes.grid(axis="y", alpha=0.3)
    return figure


def percent_optimal_histogram(percent: np.ndarray, hard: np.ndarray | None = None,
                              metric: str = "% of optimal true value") -> Figure:
    """Histogram over grids of the plan's % of optimal true value: soft reward, and hard beside it when given.

    Args:
        percent: the soft-reward plan's % of the optimal true value per grid ``[G]``.
        hard: the same for the hard-reward plan ``[G]``, or None.
        metric: the name of the binned metric, for the horizontal axis.
    """
    series = {"soft": np.asarray(percent, dtype=np.float64)}
    if hard is not None:
        series["hard"] = np.asarray(hard, dtype=np.float64)
    for name, values in series.items():
        require(values.ndim == 1 and values.size >= 1 and bool(np.isfinite(values).all()), name,
                "a non-empty 1-D array of finite percentages", values.shape)
    lowest = min(float(values.min()) for values in series.values())
    highest = max(100.0, *(float(values.max()) for values in series.values()))
    bins = np.linspace(min(lowest, highest - 1.0), highest, 26)
    figure = Figure(figsize=(6.0, 4.0), layout="constrained")
    axes = figure.subplots()
    for colour, (name, values) in zip(_colours(len(series)), series.items()):
        axes.hist(values, bins=bins, color=colour, alpha=0.55,
                  label=f"{name} (mean {values.mean():.1f}%, {values.size} grids)")
        axes.axvline(values.mean(), color=colour, linestyle="--", linewidth=1)
    axes.set_xlabel(metric)
    axes.set_ylabel("grids")
    axes.set_title("plans on the learned reward, one per grid")
    axes.legend(loc="upper left", fontsize="small")
    return figure
