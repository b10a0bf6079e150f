"""The study figures of a sweep's parent run: every label inside the figure, the metric named, keys shortened."""

from __future__ import annotations

import matplotlib
import numpy as np
import optuna
import pytest
from matplotlib.layout_engine import ConstrainedLayoutEngine
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState

from ddt_lightning.sweep.figures import STUDY_FIGURES, labelled_copy, study_figures

METRIC = "val/pref_acc"
# Long dotted keys as a sweep over a plug-in reward net names them; two of them end in weight_decay.
SPACE = {
    "model.reward_net.init_args.depth": IntDistribution(1, 4),
    "model.reward_net.init_args.num_classes": IntDistribution(2, 6),
    "model.reward_net.init_args.learn_beta": CategoricalDistribution([False, True]),
    "model.reward_net.init_args.beta": FloatDistribution(0.3, 10.0, log=True),
    "model.reward_net.init_args.weight_decay": FloatDistribution(1e-6, 1e-2, log=True),
    "model.weight_decay": FloatDistribution(1e-6, 1e-2, log=True),
    "model.lr": FloatDistribution(3e-4, 3e-2, log=True),
}
LABELS = {"depth", "num_classes", "learn_beta", "beta", "reward_net.weight_decay", "model.weight_decay", "lr"}


def _sample(distribution: object, rng: np.random.Generator) -> object:
    if isinstance(distribution, CategoricalDistribution):
        return distribution.choices[int(rng.integers(len(distribution.choices)))]
    if isinstance(distribution, IntDistribution):
        return int(rng.integers(distribution.low, distribution.high + 1))
    return float(np.exp(rng.uniform(np.log(distribution.low), np.log(distribution.high))))


@pytest.fixture
def study() -> optuna.Study:
    """Ten trials over :data:`SPACE`: eight complete, a pruned one (number 3) and a failed one (number 6)."""
    rng = np.random.default_rng(0)
    study = optuna.create_study(direction="maximize")
    for number in range(10):
        params = {key: _sample(distribution, rng) for key, distribution in SPACE.items()}
        if number == 6:
            study.add_trial(optuna.create_trial(state=TrialState.FAIL))
            continue
        state = TrialState.PRUNED if number == 3 else TrialState.COMPLETE
        study.add_trial(optuna.create_trial(
            state=state, value=float(rng.uniform(0.5, 1.0)) if state == TrialState.COMPLETE else None,
            params=params, distributions=SPACE, intermediate_values={0: 0.5}))
    return study


def _drawn_labels(figure: matplotlib.figure.Figure) -> list[matplotlib.text.Text]:
    """Every drawn tick label (ticks inside the axis' view only), axis label, title, annotation and legend entry."""
    texts = []
    for axes in figure.axes:
        texts += [axes.title, axes.xaxis.label, axes.yaxis.label, *axes.texts]
        if axes.get_legend() is not None:
            texts += axes.get_legend().get_texts()
        for axis in (axes.xaxis, axes.yaxis):
            if not axis.get_visible():
                continue
            low, high = sorted(axis.get_view_interval())
            slack = 1e-9 * (high - low)
            for locations, labels in ((axis.get_majorticklocs(), axis.get_majorticklabels()),
                                      (axis.get_minorticklocs(), axis.get_minorticklabels())):
                texts += [label for location, label in zip(locations, labels)
                          if low - slack <= location <= high + slack]
    return [text for text in texts if text.get_visible() and text.get_text()]


def test_the_labelled_copy_shortens_keys_and_keeps_trial_numbers_and_values(study):
    copy = labelled_copy(study)
    trials, copied = study.get_trials(), copy.get_trials()
    assert [t.number for t in copied] == [t.number for t in trials]
    for trial, twin in zip(trials, copied):
        if trial.state in (TrialState.COMPLETE, TrialState.PRUNED):
            assert (twin.state, twin.value) == (trial.state, trial.value)
            assert set(twin.params) == LABELS
            assert sorted(map(str, twin.params.values())) == sorted(map(str, trial.params.values()))
        else:
            assert twin.state == TrialState.FAIL and twin.params == {}


def test_every_study_figure_holds_its_labels_inside_and_names_the_metric(study):
    style = dict(matplotlib.rcParams)
    figures = study_figures(study, METRIC)
    # Optuna's plots switch style sheets; none of that stays behind for the figures drawn after them.
    assert dict(matplotlib.rcParams) == style
    assert list(figures) == list(STUDY_FIGURES)
    for name, figure in figures.items():
        assert isinstance(figure.get_layout_engine(), ConstrainedLayoutEngine), name
        figure.canvas.draw()  # Agg, as when MLflow saves it
        renderer = figure.canvas.get_renderer()
        inside = figure.bbox.padded(1.0)  # a pixel of rounding
        texts = _drawn_labels(figure)
        assert len(texts) > 10, name
        for text in texts:
            extent = text.get_window_extent(renderer)
            assert inside.contains(extent.x0, extent.y0) and inside.contains(extent.x1, extent.y1), (
                name, text.get_text(), extent.bounds, figure.bbox.bounds)
        words = {text.get_text() for text in texts}
        assert not any("init_args" in word or "Objective Value" in word for word in words), (name, words)
        if name != "optimization_history":
            # Each searched param is labelled by its short name; the parallel-coordinate plot cuts any label of
            # 20 characters or more to 17 and "...".
            cut = name == "parallel_coordinate"
            expected = {label[:17] + "..." if cut and len(label) >= 20 else label for label in LABELS}
            assert expected <= words, (name, expected - words)
        matplotlib.pyplot.close(figure)
    axes = {name: figure.axes for name, figure in figures.items()}
    # The objective's axes say which metric they show.
    assert axes["optimization_history"][0].get_ylabel() == METRIC
    assert axes["slice"][0].get_ylabel() == METRIC  # the panels share it
    assert axes["parallel_coordinate"][0].get_xticklabels()[0].get_text() == METRIC


def test_a_study_of_one_complete_trial_draws_its_history_and_says_in_one_line_what_it_skips(study, recwarn):
    one = optuna.create_study(direction="maximize")
    one.add_trial(study.trials[0])
    one.add_trial(study.trials[3])  # pruned: no value to compare
    figures = study_figures(one, METRIC)
    assert list(figures) == ["optimization_history"]
    # Optuna's note that its matplotlib plots are experimental aside (the sweep's console filters it by name).
    assert [str(warning.message) for warning in recwarn
            if not issubclass(warning.category, optuna.exceptions.ExperimentalWarning)] == [
        "study figures param_importances, parallel_coordinate, slice skipped: they compare at least 2 complete "
        "trials, and the study has 1"]
    matplotlib.pyplot.close(figures["optimization_history"])


def test_a_multi_objective_studys_figures_plot_the_first_objective_and_importances_rate_its_high_values(monkeypatch):
    import matplotlib.pyplot as plt

    import ddt_lightning.sweep.figures as figures_module
    from ddt_lightning.sweep.runs import _log_study_figures

    study = optuna.create_study(directions=["maximize", "minimize"])
    for number, values in enumerate([(0.9, 7.0), (0.8, 3.0)]):
        study.add_trial(optuna.create_trial(values=list(values), params={"model.lr": 0.01 * (number + 1)},
                                            distributions={"model.lr": FloatDistribution(1e-3, 1e-1)}))
    targets = {}

    def recording(name):
        def plot(copy, target=None, target_name=None):
            targets[name] = [target(trial) for trial in copy.get_trials()]
            return plt.subplots()[1]
        return plot

    monkeypatch.setattr(figures_module, "STUDY_FIGURES", {name: recording(name) for name in STUDY_FIGURES})

    class Tracking:  # the one MlflowClient call the figures make
        def log_figure(self, run_id, figure, path):
            plt.close(figure)

    assert _log_study_figures(Tracking(), "p", study, METRIC, several=True) == list(STUDY_FIGURES)
    # Each plot shows val/pref_acc, the first objective; Optuna's importances rate low targets, so theirs is negated.
    assert targets == {name: [-0.9, -0.8] if name == "param_importances" else [0.9, 0.8] for name in STUDY_FIGURES}
