"""The study figures of a sweep's parent run: Optuna's matplotlib plots, labelled with the metric and short keys,
and with several objectives the Pareto front."""

from __future__ import annotations

import warnings
from collections import defaultdict
from collections.abc import Callable, Collection, Sequence

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import optuna  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
from optuna.study import StudyDirection  # noqa: E402
from optuna.trial import FrozenTrial, TrialState, create_trial  # noqa: E402
from optuna.visualization import matplotlib as optuna_plots  # noqa: E402

from ddt_lightning.sweep.space import short_names  # noqa: E402

STUDY_FIGURES: dict[str, Callable[..., object]] = {
    "optimization_history": optuna_plots.plot_optimization_history,
    "param_importances": optuna_plots.plot_param_importances,
    "parallel_coordinate": optuna_plots.plot_parallel_coordinate,
    "slice": optuna_plots.plot_slice,
}

PED_ANOVA_TARGET_WARNING = "PedAnovaImportanceEvaluator computes the importances of params to achieve low `target`"


def labelled_copy(study: optuna.Study) -> optuna.Study:
    """An in-memory copy of ``study`` whose params carry :func:`short_names`, with the same trial numbers.

    COMPLETE and PRUNED trials are copied whole; any other trial is kept as an empty FAIL trial, which the
    plots leave out, so that every copied trial keeps its number.
    """
    trials = study.get_trials(deepcopy=False)
    names = short_names(sorted({key for trial in trials for key in trial.params}))
    copy = optuna.create_study(directions=study.directions)
    for trial in trials:
        if trial.state not in (TrialState.COMPLETE, TrialState.PRUNED):
            copy.add_trial(create_trial(state=TrialState.FAIL))
            continue
        copy.add_trial(create_trial(
            state=trial.state, values=trial.values,
            params={names[key]: value for key, value in trial.params.items()},
            distributions={names[key]: value for key, value in trial.distributions.items()},
            intermediate_values=trial.intermediate_values,
        ))
    return copy


def study_figures(study: optuna.Study, metric: str, target: Callable[[FrozenTrial], float] | None = None
                  ) -> dict[str, Figure]:
    """Each study figure that the study's trials allow, its axes naming ``metric``; warn for each one skipped.

    ``target`` picks the plotted value of a multi-objective study's trial. The figures use constrained layout, so
    every label is placed inside the figure, on screen and in a saved file.
    """
    copy = labelled_copy(study)
    figures = {}
    plots = STUDY_FIGURES
    complete = len(copy.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    if complete < 2:
        # Over fewer than two finished trials the others have nothing to compare: importances are undefined and
        # matplotlib warns at each panel's zero-width axis range. One line says so instead.
        plots = {name: plot for name, plot in STUDY_FIGURES.items() if name == "optimization_history"}
        warnings.warn(f"study figures {', '.join(name for name in STUDY_FIGURES if name not in plots)} skipped: they "
                      f"compare at least 2 complete trials, and the study has {complete}", stacklevel=2)
    for name, plot in plots.items():
        options: dict = {"target_name": metric}
        if target is not None:
            options["target"] = target
            if name == "param_importances" and copy.directions[0] == StudyDirection.MAXIMIZE:
                # Given a target, Optuna's importances rate the params by how they reach *low* values of it.
                options["target"] = lambda trial: -target(trial)
        # rc_context also undoes the style sheet that some of Optuna's plots switch to.
        with matplotlib.rc_context({"figure.constrained_layout.use": True}), warnings.catch_warnings():
            # Optuna warns whenever importances get a target, that they rate low values; the target above is negated
            # where that matters.
            warnings.filterwarnings("ignore", message=PED_ANOVA_TARGET_WARNING, category=UserWarning)
            try:
                axes = plot(copy, **options)
            except (ValueError, RuntimeError, ZeroDivisionError) as error:
                # Importances need two complete trials with varied params; the others need one.
                warnings.warn(f"study figure {name} skipped: {error}", stacklevel=2)
                continue
        figure = (axes.flat[0] if hasattr(axes, "flat") else axes).figure
        # Some plots ask for tight layout themselves; constrained layout also makes room for colorbars.
        figure.set_layout_engine("constrained")
        figures[name] = figure
    return figures


# Where a point's label may go, in points from the point, tried in turn until it overlaps no label placed before.
LABEL_OFFSETS = ((4, 3), (4, -11), (-4, 3), (-4, -11), (4, 12), (-4, 12), (4, -20), (-4, -20))


def _label_points(axes: Axes, labels: Sequence[tuple[str, tuple[float, float], dict]]) -> None:
    """Annotate each ``(text, point, style)`` in order, each at the first offset clear of the labels before it."""
    axes.figure.canvas.draw()  # lay the figure out first, so the labels' extents are final
    renderer = axes.figure.canvas.get_renderer()
    placed: list = []
    for text, point, style in labels:
        # Where every offset overlaps, the label goes at the first one after all.
        candidates = (*LABEL_OFFSETS, LABEL_OFFSETS[0])
        for tried, (dx, dy) in enumerate(candidates, start=1):
            note = axes.annotate(text, point, textcoords="offset points", xytext=(dx, dy),
                                 ha="left" if dx > 0 else "right", fontsize=8, **style)
            # Kept out of the layout, which would otherwise move the axes and every label already placed.
            note.set_in_layout(False)
            extent = note.get_window_extent(renderer)
            if tried == len(candidates) or not any(extent.overlaps(other) for other in placed):
                break
            note.remove()
        placed.append(extent)


def pareto_front_figure(trials: Sequence[FrozenTrial], front: Collection[int], metrics: Sequence[str]) -> Figure:
    """The first objective against the second for COMPLETE ``trials``: the front (trial numbers ``front``) joined
    and highlighted, every point labelled with its trial numbers."""
    points: dict[tuple[float, float], list[int]] = defaultdict(list)
    for trial in trials:
        points[(trial.values[1], trial.values[0])].append(trial.number)
    on_front = sorted(point for point, numbers in points.items() if set(numbers) & set(front))
    others = [point for point in points if point not in on_front]
    figure, axes = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
    if others:
        axes.scatter(*zip(*others), color="0.6", s=28, label=f"dominated ({sum(len(points[p]) for p in others)})")
    axes.plot(*zip(*on_front), "-o", color="C3", markersize=7,
              label=f"Pareto front ({sum(len(points[p]) for p in on_front)})")
    if all(float(x).is_integer() for x, _ in points):
        axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes.set_xlabel(metrics[1])
    axes.set_ylabel(metrics[0])
    axes.set_title(f"Pareto front: {len(front)} of {len(trials)} trials (labels: trial numbers)")
    axes.legend(loc="best", fontsize=8)
    axes.margins(0.08)
    # Trials with the same values share one point, so they share one label; the front's labels are placed first.
    front_style, other_style = {"color": "C3", "fontweight": "bold"}, {"color": "0.35"}
    _label_points(axes, [(", ".join(map(str, sorted(points[point]))), point, front_style) for point in on_front]
                  + [(", ".join(map(str, sorted(points[point]))), point, other_style) for point in sorted(others)])
    return figure
