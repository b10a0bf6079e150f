"""The study figures of a sweep's parent run: Optuna's matplotlib plots, labelled with the metric and short keys."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import matplotlib

matplotlib.use("Agg")

import optuna  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from optuna.trial import TrialState, create_trial  # noqa: E402
from optuna.visualization import matplotlib as optuna_plots  # noqa: E402

from ddt_lightning.sweep.space import short_names  # noqa: E402

STUDY_FIGURES: dict[str, Callable[..., object]] = {
    "optimization_history": optuna_plots.plot_optimization_history,
    "param_importances": optuna_plots.plot_param_importances,
    "parallel_coordinate": optuna_plots.plot_parallel_coordinate,
    "slice": optuna_plots.plot_slice,
}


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
            state=trial.state, value=trial.value,
            params={names[key]: value for key, value in trial.params.items()},
            distributions={names[key]: value for key, value in trial.distributions.items()},
            intermediate_values=trial.intermediate_values,
        ))
    return copy


def study_figures(study: optuna.Study, metric: str) -> dict[str, Figure]:
    """Each study figure that the study's trials allow, its axes naming ``metric``; warn for each one skipped.

    The figures use constrained layout, so every label is placed inside the figure, on screen and in a saved file.
    """
    copy = labelled_copy(study)
    figures = {}
    for name, plot in STUDY_FIGURES.items():
        # rc_context also undoes the style sheet that some of Optuna's plots switch to.
        with matplotlib.rc_context({"figure.constrained_layout.use": True}):
            try:
                axes = plot(copy, target_name=metric)
            except (ValueError, RuntimeError, ZeroDivisionError) as error:
                # Importances need two complete trials with varied params; the others need one.
                warnings.warn(f"study figure {name} skipped: {error}", stacklevel=2)
                continue
        figure = (axes.flat[0] if hasattr(axes, "flat") else axes).figure
        # Some plots ask for tight layout themselves; constrained layout also makes room for colorbars.
        figure.set_layout_engine("constrained")
        figures[name] = figure
    return figures
