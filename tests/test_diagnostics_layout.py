"""Every figure the diagnostics save reads whole: each label lies inside the figure as drawn and as saved."""

import pytest
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine
from matplotlib.text import Text

from conftest import tiny_cartpole_data as cartpole  # called inside the tests the CASES table names
from ddt_lightning.diagnostics.outputs import diagnostic_figures, write_diagnostics
from ddt_lightning.tree import SoftDecisionTree
from test_diagnostics_outputs import TinyImages, UnknownTruth
from test_diagnostics_reward_nets import LinearReward

LONG_NAMES = ["cart_position_in_metres_from_centre", "pole_angle_in_radians_from_upright"]


def labels(figure: Figure) -> list[Text]:
    """The titles, axis labels and drawn tick labels of every axes, and the figure's own texts."""
    texts = [*figure.texts, *(artist for artist in figure.artists if isinstance(artist, Text))]
    for axes in figure.axes:
        texts += [axes.title, axes.xaxis.label, axes.yaxis.label]
        for axis in (axes.xaxis, axes.yaxis):
            low, high = sorted(axis.get_view_interval())
            # Ticks outside the view are not drawn.
            texts += [label for tick in axis.get_major_ticks() if low <= tick.get_loc() <= high
                      for label in (tick.label1, tick.label2)]
    return [text for text in texts if text.get_visible() and text.get_text()]


def labels_outside(figure: Figure) -> list[str]:
    """Each label whose drawn extent leaves the figure, with its extent in pixels."""
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    renderer = canvas.get_renderer()
    page = figure.bbox
    outside = []
    for text in labels(figure):
        box = text.get_window_extent(renderer)
        # Half a pixel of slack for rounding.
        if box.x0 < page.x0 - 0.5 or box.y0 < page.y0 - 0.5 or box.x1 > page.x1 + 0.5 or box.y1 > page.y1 + 0.5:
            outside.append(f"{text.get_text()!r} at {tuple(round(v) for v in box.extents)}")
    return outside


CASES = {
    "cartpole depth 1": (lambda: SoftDecisionTree(2, depth=1), cartpole),
    "cartpole depth 2": (lambda: SoftDecisionTree(2, depth=2), cartpole),
    "cartpole depth 5 (subtree pages)": (lambda: SoftDecisionTree(2, depth=5), cartpole),
    "cartpole long feature names": (lambda: SoftDecisionTree(2, depth=2), lambda: cartpole(feature_names=LONG_NAMES)),
    "cartpole linear reward": (lambda: LinearReward([1.0, -1.0]), cartpole),
    "three features, no true reward": (lambda: SoftDecisionTree(3, depth=2), UnknownTruth),
    "images 1x4x5 depth 2": (lambda: SoftDecisionTree(20, depth=2), TinyImages),
    "images 1x28x28 depth 1": (lambda: SoftDecisionTree(784, depth=1), lambda: TinyImages((1, 28, 28))),
    "images 1x28x28 depth 3": (lambda: SoftDecisionTree(784, depth=3), lambda: TinyImages((1, 28, 28))),
}


def check_figures(net, datamodule) -> list[str]:
    """Draw every figure of the diagnostics, assert each reads whole, and return their names."""
    names = []
    for name, figure in diagnostic_figures(net, datamodule):
        # Constrained layout: savefig lays the figure out as drawing it does, with no cropping.
        assert isinstance(figure.get_layout_engine(), ConstrainedLayoutEngine), name
        assert labels_outside(figure) == [], name
        names.append(name)
    return names


@pytest.mark.parametrize("case", CASES)
def test_every_saved_figure_holds_its_labels(case):
    make_net, make_data = CASES[case]
    torch.manual_seed(0)
    assert check_figures(make_net(), make_data())  # every case has figures to check


@pytest.mark.parametrize(("make_net", "make_data"), [
    (lambda: SoftDecisionTree(2, depth=2), cartpole),
    (lambda: LinearReward([1.0, -1.0]), cartpole),
    (lambda: SoftDecisionTree(20, depth=2), TinyImages),
], ids=["cartpole tree", "cartpole linear reward", "images tree"])
def test_the_checked_figures_are_the_saved_ones(make_net, make_data, tmp_path):
    net, datamodule = make_net(), make_data()
    saved = [name for name in write_diagnostics(net, datamodule, tmp_path).files if name.endswith(".png")]
    assert [name for name, _ in diagnostic_figures(net, datamodule)] == saved
