"""Figures render without a display and carry the expected axes, titles and values."""

import os
import subprocess
import sys

import pytest
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.text import Text

from ddt_lightning.diagnostics.node_maps import feature_grid, pixel_toggle_maps, routing_grids, weight_maps
from ddt_lightning.diagnostics.plots import (
    plot_class_rewards,
    plot_pixel_toggle_maps,
    plot_returns_scatter,
    plot_reward_maps,
    plot_routing_maps,
    plot_weight_maps,
    toggle_titles,
)
from ddt_lightning.diagnostics.tree_diagram import plot_tree, plot_tree_pages
from ddt_lightning.tree import SoftDecisionTree


def render(figure: Figure, tmp_path) -> None:
    # savefig goes through the Agg canvas: no display, no pyplot.
    figure.savefig(tmp_path / "figure.png")
    assert (tmp_path / "figure.png").stat().st_size > 0


def titles(figure: Figure) -> list[str]:
    return [axes.get_title() for axes in figure.axes]


RENDER_WITHOUT_BACKEND = """
import torch
from ddt_lightning.diagnostics.tree_diagram import plot_tree
from ddt_lightning.tree import SoftDecisionTree
tree = SoftDecisionTree(2, depth=2)
plot_tree(tree, torch.rand(3, 5, 5)).savefig(OUT)
print("rendered")
import matplotlib.pyplot
matplotlib.pyplot.figure()
"""


def test_figures_render_without_any_display_backend(tmp_path):
    # With an unusable backend pyplot cannot make a figure, but ours are plain Figures on the Agg canvas.
    code = RENDER_WITHOUT_BACKEND.replace("OUT", repr(str(tmp_path / "tree.png")))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env={**os.environ, "MPLBACKEND": "module://no_such_backend", "DISPLAY": ""})
    assert result.stdout.strip() == "rendered" and (tmp_path / "tree.png").stat().st_size > 0
    assert "No module named 'no_such_backend'" in result.stderr  # pyplot did need the backend


def test_tree_diagram_draws_nodes_leaves_and_marked_edges(tmp_path):
    torch.manual_seed(0)
    tree = SoftDecisionTree(2, depth=2, reward_values=[-1.0, 0.5, 2.0])
    figure = plot_tree(tree, torch.rand(3, 10, 12), extent=(0, 1, 0, 1), axis_labels=("x", "theta"))
    render(figure, tmp_path)
    rewards = tree.leaf_rewards().tolist()
    assert titles(figure)[:7] == ["node 0", "node 1", "node 2"] + [
        f"leaf {l}\nE[r] = {rewards[l]:.3f}" for l in range(4)
    ]
    assert len(figure.axes) == 8  # 3 nodes, 4 leaves, 1 colour bar
    assert figure.axes[-1].get_ylabel() == "P(go left)"  # the colour bar
    leaf = figure.axes[3]
    assert [label.get_text() for label in leaf.get_xticklabels()] == ["-1", "0.5", "2"]
    heights = [patch.get_height() for patch in leaf.patches]
    assert heights == pytest.approx(tree.leaf_distributions()[0].tolist())
    assert figure.axes[0].get_xlabel() == "x" and figure.axes[0].get_ylabel() == "theta"
    assert figure.axes[0].images[0].origin == "lower"  # a feature grid grows upwards


def test_tree_diagram_marks_each_edge_between_its_parent_and_child():
    tree = SoftDecisionTree(2, depth=2)
    figure = plot_tree(tree, torch.rand(3, 4, 4))
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    renderer = canvas.get_renderer()
    marks = [artist for artist in figure.artists if isinstance(artist, Text) and artist.get_text()]
    assert [mark.get_text() for mark in marks] == ["L", "R"] * 3
    # Edges in breadth-first order: node 0 -> nodes 1, 2; node 1 -> leaves 0, 1; node 2 -> leaves 2, 3.
    ends = [(0, 1), (0, 2), (1, 3), (1, 4), (2, 5), (2, 6)]
    for mark, (parent, child) in zip(marks, ends):
        box = mark.get_window_extent(renderer)
        above, below = figure.axes[parent].get_tightbbox(renderer), figure.axes[child].get_tightbbox(renderer)
        # Each mark sits in the gap between its parent's labels and its child's title, on the child's side.
        assert below.y1 < box.y0 and box.y1 < above.y0
        parent_x, child_x = figure.axes[parent].bbox.x0 + figure.axes[parent].bbox.width / 2, \
            figure.axes[child].bbox.x0 + figure.axes[child].bbox.width / 2
        assert min(parent_x, child_x) < (box.x0 + box.x1) / 2 < max(parent_x, child_x)
        assert (child_x < parent_x) == (mark.get_text() == "L")


def test_trees_deeper_than_four_get_one_page_per_subtree():
    tree = SoftDecisionTree(2, depth=5)
    pages = plot_tree_pages(tree, torch.rand(tree.num_internal, 4, 4))
    rewards = tree.leaf_rewards().detach()
    assert len(pages) == 1 + 16
    first = titles(pages[0])
    assert first[:15] == [f"node {i}" for i in range(15)] and not any(t.startswith("leaf") for t in first)
    assert titles(pages[1])[:3] == ["node 15", "leaf 0\nE[r] = " + f"{float(rewards[0]):.3f}",
                                    "leaf 1\nE[r] = " + f"{float(rewards[1]):.3f}"]
    assert titles(pages[16])[0] == "node 30"
    assert pages[0].axes[0].images[0].origin == "upper"  # without an extent the maps are images, row 0 on top
    assert pages[16].get_suptitle() == "Reward tree (subtree under node 30)"


def test_pixel_toggle_maps_match_a_hand_computation():
    tree = SoftDecisionTree(2 * 3 * 4, depth=1)
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.linspace(-1, 1, 24)[None])
        tree.nodes.bias.fill_(0.2)
    baseline = torch.full((2, 3, 4), 0.3)
    maps = pixel_toggle_maps(tree, baseline)
    assert maps.shape == (1, 3, 4)
    # Pixel (1, 2) spans flat features 6 (channel 0) and 18 (channel 1), whose weights sum to w6 + w18 = 2/23; all
    # 24 weights sum to 0, so the baseline's logit is the bias alone. Toggled on (1.0), the logit moves by
    # 0.7 * 2/23; off (0.0), by -0.3 * 2/23.
    expected = torch.sigmoid(torch.tensor(0.2 + 0.7 * 2 / 23)) - torch.sigmoid(torch.tensor(0.2 - 0.3 * 2 / 23))
    assert float(maps[0, 1, 2]) == pytest.approx(float(expected), abs=1e-6)
    assert float(weight_maps(tree, (2, 3, 4))[0, 1, 2]) == pytest.approx(2 / 23, abs=1e-6)
    assert float(weight_maps(tree, (2, 3, 4))[0, 0, 0]) == pytest.approx(-1 + (-1 + 24 / 23), abs=1e-6)  # w0 + w12


def test_boundary_toggles_average_over_the_images_nearest_each_nodes_boundary_and_prototypes_go_each_way():
    from ddt_lightning.diagnostics.node_maps import boundary_pixel_toggle_maps, node_prototypes

    tree = SoftDecisionTree(4, depth=1)
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
        tree.nodes.bias.zero_()
    # Images 1x2x2 whose first pixel is -6, -0.1, 0.2 and 5: the two nearest the boundary are 1 and 2.
    images = torch.zeros(4, 1, 2, 2)
    images[:, 0, 0, 0] = torch.tensor([-6.0, -0.1, 0.2, 5.0])
    maps = boundary_pixel_toggle_maps(tree, images, on_value=1.0, off_value=0.0, count=2)
    expected = (pixel_toggle_maps(tree, images[1], 1.0, 0.0)[0] + pixel_toggle_maps(tree, images[2], 1.0, 0.0)[0]) / 2
    torch.testing.assert_close(maps[0], expected)
    left, right = node_prototypes(tree, images, count=1)
    assert (left.tolist(), right.tolist()) == ([[3]], [[0]])
    # At depth 2 (every node splitting on the first pixel) a deeper node's scores carry the mass reaching it: node 1
    # is reached with sigmoid(x), so its surest right-goer sigmoid(x) (1 - sigmoid(x)) is the image nearest 0
    # (x = -0.1: 0.2494, against 0.2475 at x = 0.2), not the image that goes most surely right (x = -6).
    deeper = SoftDecisionTree(4, depth=2)
    with torch.no_grad():
        deeper.nodes.weight.copy_(torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(3, -1))
        deeper.nodes.bias.zero_()
    left, right = node_prototypes(deeper, images, count=1)
    assert (left.tolist(), right.tolist()) == ([[3], [3], [1]], [[0], [1], [0]])


def test_image_figures_have_one_titled_map_and_colour_bar_per_node(tmp_path):
    tree = SoftDecisionTree(1 * 5 * 6, depth=2)
    maps = pixel_toggle_maps(tree, torch.rand(1, 5, 6))
    maps[2] *= 0.001  # a node whose toggles barely move it: marked blank
    toggle = plot_pixel_toggle_maps(maps)
    weights = plot_weight_maps(weight_maps(tree, (1, 5, 6)))
    largest = maps.flatten(1).abs().max(1).values.tolist()
    expected = {toggle: [f"node 0 (max |Δp| {largest[0]:.3f})", f"node 1 (max |Δp| {largest[1]:.3f})",
                         f"node 2: blank (max |Δp| {largest[2]:.3f})"], weights: ["node 0", "node 1", "node 2"]}
    for figure in (toggle, weights):
        render(figure, tmp_path)
        assert [t for t in titles(figure) if t] == expected[figure]
        images = [axes.images[0] for axes in figure.axes if axes.images]
        assert len(images) == 3 and images[0].get_array().shape == (5, 6)
        low, high = images[0].get_clim()
        assert low == pytest.approx(-high)  # diverging map centred on 0
        assert images[0].get_cmap().name == "RdBu_r"
        assert images[0].origin == "upper" and images[0].axes.get_aspect() == 1.0  # square pixels, row 0 on top
    assert toggle.axes[-1].get_ylabel() == "P(left | on) − P(left | off)"
    assert toggle.get_suptitle() == "Pixel toggle per node, on the mean training image"
    # A node the effective tree removes says why.
    assert toggle_titles(maps, removed={2: "all left", 1: "its leaves merge"})[1:] == [
        f"node 1 (max |Δp| {largest[1]:.3f})\nremoved: its leaves merge",
        f"node 2: blank (max |Δp| {largest[2]:.3f})\nremoved: all left"]


def test_routing_and_reward_maps_cover_the_range_of_the_data(tmp_path):
    states = torch.stack((torch.linspace(-3, 5, 50), torch.linspace(-14, 15, 50), torch.zeros(50)), dim=-1)
    x_axis, y_axis, grid = feature_grid(states, (0, 1), resolution=20, margin=0.0)
    assert (float(x_axis[0]), float(x_axis[-1]), float(y_axis[0]), float(y_axis[-1])) == (-3, 5, -14, 15)
    assert torch.equal(grid[..., 2], torch.zeros(20, 20)) and torch.equal(grid[3, :, 0], x_axis)
    tree = SoftDecisionTree(3, depth=1)
    maps = routing_grids(tree, grid)
    assert torch.allclose(maps[0, 4, 7], tree.routing_probs(grid[4, 7])[0])
    figure = plot_routing_maps(maps, x_axis, y_axis, ("cart_position", "pole_angle"), states[:, :2])
    render(figure, tmp_path)
    axes = figure.axes[0]
    assert axes.get_title() == "node 0" and axes.get_xlabel() == "cart_position"
    assert axes.images[0].get_extent() == [-3.0, 5.0, -14.0, 15.0]
    assert len(axes.collections) == 1  # the training states
    # With each node's prototypes, one key at the bottom says what the markers are.
    prototypes = [(states[:3, :2], states[-3:, :2])]
    keyed = plot_routing_maps(maps, x_axis, y_axis, ("cart_position", "pole_angle"), states[:, :2], prototypes)
    render(keyed, tmp_path)
    (key,) = keyed.legends
    assert [text.get_text() for text in key.get_texts()] == ["training states", "most surely left",
                                                             "most surely right"]
    rewards = plot_reward_maps(tree(grid), tree.hard_reward(grid), torch.zeros(20, 20), x_axis, y_axis,
                               ("cart_position", "pole_angle"), (0.0, 1.0))
    render(rewards, tmp_path)
    full = ", over the range the data covers"
    assert [t for t in titles(rewards) if t] == [f"learned soft reward{full}", f"learned hard reward{full}",
                                                 f"true reward{full}"]
    assert all(axes.images[0].get_clim() == (0.0, 1.0) for axes in rewards.axes if axes.images)
    no_truth = plot_reward_maps(tree(grid), tree.hard_reward(grid), None, x_axis, y_axis, ("a", "b"), (0.0, 1.0))
    assert [t for t in titles(no_truth) if t] == [f"learned soft reward{full}", f"learned hard reward{full}"]


def test_reward_maps_zoom_to_the_true_region_and_outline_it_on_the_learned_panels(tmp_path):
    from ddt_lightning.diagnostics.plots import zoom_window

    x_axis, y_axis = torch.linspace(-4, 4, 81), torch.linspace(-2, 2, 41)
    xs, ys = torch.meshgrid(x_axis, y_axis, indexing="xy")
    # The true reward is 1 in |x| <= 1, |y| <= 0.5; the learned one steps at y = 0 only (it ignores x).
    true = ((xs.abs() <= 1) & (ys.abs() <= 0.5)).float()
    learned = (ys > 0).float()
    window = zoom_window(x_axis, y_axis, learned, true)
    # The marked cells span x in [-4, 4] (the learned step runs across) and y in [-0.5, 0.5]; 25% margin in y.
    assert window == pytest.approx((-4.0, 4.0, -0.75, 0.75))
    assert zoom_window(x_axis, y_axis, torch.zeros_like(learned), None) is None
    # From states: the true region's box (|x| <= 1, |y| <= 0.5) widened by its own size, inside the grid.
    from ddt_lightning.diagnostics.plots import true_region_window

    points = torch.stack((xs.flatten(), ys.flatten()), dim=1)
    assert true_region_window(points, true.flatten(), (-4.0, 4.0, -2.0, 2.0)) == pytest.approx((-3.0, 3.0, -1.5, 1.5))
    assert true_region_window(points, torch.zeros(points.shape[0]), (-4.0, 4.0, -2.0, 2.0)) is None
    zoom_x, zoom_y = torch.linspace(-4, 4, 81), torch.linspace(-0.75, 0.75, 31)
    zx, zy = torch.meshgrid(zoom_x, zoom_y, indexing="xy")
    zoom = ((zy > 0).float(), None, ((zx.abs() <= 1) & (zy.abs() <= 0.5)).float(), zoom_x, zoom_y)
    figure = plot_reward_maps(learned, None, true, x_axis, y_axis, ("x", "y"), (0.0, 1.0), zoom)
    render(figure, tmp_path)
    panels = [axes for axes in figure.axes if axes.images]
    assert [axes.get_title() for axes in panels] == [
        "learned soft reward, zoomed to where the reward changes", "true reward, zoomed to where the reward changes",
        "learned soft reward, over the range the data covers", "true reward, over the range the data covers"]
    # The learned panels carry the true region's outline; the true panels do not.
    assert [len(axes.collections) > 0 for axes in panels] == [True, False, True, False]
    assert panels[0].images[0].get_extent() == [-4.0, 4.0, -0.75, 0.75]


def test_returns_scatter_and_class_rewards(tmp_path):
    true = torch.tensor([1.0, 2.0, 3.0, 4.0])
    scatter = plot_returns_scatter(torch.tensor([0.1, 0.4, 0.3, 0.9]), true)
    render(scatter, tmp_path)
    assert scatter.axes[0].get_title() == "Held-out returns: Spearman ρ = 0.800"
    assert scatter.axes[0].get_xlabel() == "true return"
    labels = torch.tensor([0, 0, 1, 1, 7])
    figure = plot_class_rewards(labels, torch.tensor([0.2, 0.4, 0.9, 0.7, 0.5]), torch.tensor([0.0, 0, 1, 1, 0]))
    render(figure, tmp_path)
    axes = figure.axes[0]
    assert [label.get_text() for label in axes.get_xticklabels()] == ["0", "1", "7"]
    learned_bars = [patch.get_height() for patch in axes.containers[0]]
    assert learned_bars == pytest.approx([0.3, 0.8, 0.5])
    assert [patch.get_height() for patch in axes.containers[1]] == pytest.approx([0.0, 1.0, 0.0])
