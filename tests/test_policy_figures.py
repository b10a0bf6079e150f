"""The policy figures: what they draw, and every label inside the figure (checked as the diagnostics' figures are)."""

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.layout_engine import ConstrainedLayoutEngine

from ddt_lightning.checks import ConfigError
from ddt_lightning.policy.figures import final_iqm_figure, learning_curves_figure, percent_optimal_histogram
from test_diagnostics_layout import labels_outside

RNG = np.random.default_rng(0)


def curves() -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Four variants of three seeds; the seeds log at different timesteps and stop at different lengths."""
    result = {}
    for level, variant in enumerate(["true", "soft", "hard", "mlp_with_a_long_name"]):
        result[variant] = []
        for seed in range(3):
            steps = np.arange(2048, 200_000 + 2048 * seed, 2048 + 512 * seed)
            returns = 200 * (1 - np.exp(-steps / (30_000 * (level + 1)))) + RNG.normal(size=steps.size)
            result[variant].append((steps, returns))
    return result


def legend_and_annotations_outside(figure) -> list[str]:
    """The legend boxes and annotations that leave the figure (the labels helper checks axes titles and ticks)."""
    renderer = FigureCanvasAgg(figure).get_renderer()
    figure.canvas.draw()
    artists = [axes.get_legend() for axes in figure.axes if axes.get_legend()]
    artists += [text for axes in figure.axes for text in axes.texts]
    page = figure.bbox.padded(0.5)
    return [str(artist) for artist in artists
            if not (page.contains(*artist.get_window_extent(renderer).p0)
                    and page.contains(*artist.get_window_extent(renderer).p1))]


FIGURES = {
    "learning curves": lambda: learning_curves_figure(curves()),
    "final iqm": lambda: final_iqm_figure({"true": (200.0, 198.5, 200.0), "soft": (191.2, 150.0, 199.0),
                                          "hard": (190.0, 120.5, 200.0), "mlp": (156.3, 80.0, 190.0)}),
    "final iqm, one variant": lambda: final_iqm_figure({"true": (200.0, 200.0, 200.0)}),
    "histogram": lambda: percent_optimal_histogram(np.clip(RNG.normal(95, 4, 100), 70, 100),
                                                   np.clip(RNG.normal(88, 8, 100), 50, 100)),
    "histogram, soft only, all optimal": lambda: percent_optimal_histogram(np.full(100, 100.0)),
}


@pytest.mark.parametrize("make", FIGURES.values(), ids=FIGURES.keys())
def test_every_label_lies_inside_the_figure(make):
    figure = make()
    assert isinstance(figure.get_layout_engine(), ConstrainedLayoutEngine)
    assert labels_outside(figure) == []
    assert legend_and_annotations_outside(figure) == []


def test_learning_curves_draw_the_median_and_quartiles_of_each_variant():
    seeds = [(np.array([0, 10, 20]), np.array([0.0, 10.0, 20.0])),
             (np.array([0, 20]), np.array([0.0, 40.0])),  # interpolated to 20 at step 10
             (np.array([0, 10, 20, 30]), np.array([0.0, 30.0, 60.0, 90.0]))]  # step 30 is past the others' end
    figure = learning_curves_figure({"soft": seeds, "true": seeds[:1]}, metric="eval/true_return")
    (axes,) = figure.axes
    assert (axes.get_xlabel(), axes.get_ylabel()) == ("timesteps", "eval/true_return")
    soft, true = axes.get_lines()
    # At steps 0, 10, 20 the seeds are (0, 0, 0), (10, 20, 30), (20, 40, 60): medians 0, 20, 40.
    assert soft.get_xdata().tolist() == [0, 10, 20] and soft.get_ydata().tolist() == [0.0, 20.0, 40.0]
    assert true.get_ydata().tolist() == [0.0, 10.0, 20.0]
    assert soft.get_color() != true.get_color()
    # The band runs between the quartiles: at step 10, 15 and 25.
    band = axes.collections[0].get_paths()[0].vertices
    assert {15.0, 25.0} <= set(band[band[:, 0] == 10, 1].tolist())
    assert [text.get_text() for text in axes.get_legend().get_texts()] == ["soft (3 seeds)", "true (1 seeds)"]


def test_final_iqm_draws_each_variant_with_its_ci():
    figure = final_iqm_figure({"soft": (190.0, 150.0, 199.0), "hard": (180.0, 120.0, 200.0)})
    (axes,) = figure.axes
    assert axes.get_ylabel() == "IQM of eval/true_return_mean"
    assert axes.get_title() == "IQM over seeds with 95% bootstrap CI"
    assert [label.get_text() for label in axes.get_xticklabels()] == ["soft", "hard"]
    bars = [container.lines[2][0].get_segments()[0][:, 1].tolist() for container in axes.containers]
    assert bars == [[150.0, 199.0], [120.0, 200.0]]


def test_the_histogram_counts_every_grid_of_both_plans():
    soft, hard = np.array([100.0, 100.0, 90.0, 80.0]), np.array([100.0, 60.0, 70.0, 80.0])
    figure = percent_optimal_histogram(soft, hard)
    (axes,) = figure.axes
    assert axes.get_xlabel() == "% of optimal true value"
    heights = [[patch.get_height() for patch in container] for container in axes.containers]
    assert [sum(h) for h in heights] == [4, 4] and heights[0][-1] == 2  # two soft plans were optimal
    assert [text.get_text() for text in axes.get_legend().get_texts()] == ["soft (mean 92.5%, 4 grids)",
                                                                          "hard (mean 77.5%, 4 grids)"]


@pytest.mark.parametrize("make, message", [
    (lambda: final_iqm_figure({"soft": (190.0, 195.0, 199.0)}),
     "rows must be (iqm, ci_low, ci_high) with ci_low <= iqm <= ci_high but got {'soft': (190.0, 195.0, 199.0)}."),
    (lambda: learning_curves_figure({}), "curves must be at least one variant but got {}."),
    (lambda: percent_optimal_histogram(np.array([])),
     "soft must be a non-empty 1-D array of finite percentages but got (0,)."),
])
def test_bad_input_fails_with_one_line(make, message):
    with pytest.raises(ConfigError) as error:
        make()
    assert str(error.value) == message
