"""The tree diagram (the paper's Figure 3 style): node heatmaps in place, leaf bar charts, edges marked L and R.

The panels sit in a constrained-layout grid, one row of the grid per tree level with a spacer row
between levels for the edges; the colour bar stands beside the root. Each edge runs from below its
parent's labels to above its child's title; it is placed when the figure is drawn, so it follows
the layout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from matplotlib.axes import Axes
from matplotlib.backend_bases import RendererBase
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.text import Annotation
from matplotlib.transforms import Bbox

from ddt_lightning.checks import require, require_int_at_least
from ddt_lightning.diagnostics.effective import EffectiveLeaf, EffectiveNode, EffectiveTree
from ddt_lightning.tree import SoftDecisionTree

# Levels of internal nodes drawn on one page; deeper trees continue on one page per subtree.
LEVELS_PER_PAGE = 4
# Share of a bottom-level slot that its panel takes; panels of every level are this wide.
PANEL_SHARE = 0.7
# Width of the colour bar (beside the root, in the top level's free space) as a share of the page.
COLORBAR_SHARE = 0.012
# Height of the spacer row between two levels, as a share of a level's panel height.
EDGE_GAP = 0.4
# Space (points) between an edge's ends and the labels of the panels it joins.
EDGE_CLEARANCE = 3.0


def _level(node: int) -> int:
    return int(math.floor(math.log2(node + 1)))


def _below(axes: Axes, renderer: RendererBase) -> float:
    """The lowest display y of a panel with its x-axis label (every panel with tick labels has an axis label)."""
    label = axes.xaxis.label
    bottom = axes.bbox.y0
    return min(bottom, label.get_window_extent(renderer).y0) if label.get_visible() and label.get_text() else bottom


def _edge_ends(parent: Axes, child: Axes) -> Callable[[RendererBase], Bbox]:
    """The edge from ``parent`` to ``child`` in display units: a box from its start ``(0, 0)`` to its end ``(1, 1)``.

    It starts below the parent's axis label and ends above the child's title. The panels are drawn
    before the edges, so their labels already stand where the layout put them.
    """

    def ends(renderer: RendererBase) -> Bbox:
        clearance = renderer.points_to_pixels(EDGE_CLEARANCE)
        start_x = (parent.bbox.x0 + parent.bbox.x1) / 2
        end_x = (child.bbox.x0 + child.bbox.x1) / 2
        start_y = _below(parent, renderer) - clearance
        end_y = child.title.get_window_extent(renderer).y1 + clearance
        return Bbox([[start_x, start_y], [end_x, end_y]])

    return ends


def _draw_edge(figure: Figure, parent: Axes, child: Axes, side: str) -> None:
    ends = _edge_ends(parent, child)
    # An annotation's coordinates may be computed at draw time, so the line is an annotation's arrow without text.
    figure.add_artist(Annotation("", (1, 1), xycoords=ends, xytext=(0, 0), textcoords=ends,
                                 arrowprops={"arrowstyle": "-", "color": "0.4", "linewidth": 1, "shrinkA": 0,
                                             "shrinkB": 0}))
    figure.add_artist(Annotation(side, (0.5, 0.5), xycoords=ends, fontsize=9, ha="center", va="center",
                                 color="tab:blue" if side == "L" else "tab:red", fontweight="bold",
                                 bbox={"boxstyle": "round,pad=0.1", "facecolor": "white", "edgecolor": "none"}))


def _draw_node_map(axes: Axes, node: int, node_map: torch.Tensor, extent: Sequence[float] | None, cmap: str,
                   value_range: tuple[float, float], axis_labels: Sequence[str] | None) -> AxesImage:
    """Node ``node``'s map in its panel, titled, with its axes labelled (``axis_labels``) or bare."""
    # A grid over features has its origin at the bottom; an image has row 0 at the top.
    image = axes.imshow(node_map.detach().numpy(), origin="lower" if extent is not None else "upper",
                        aspect="auto" if extent is not None else "equal", cmap=cmap, vmin=value_range[0],
                        vmax=value_range[1], extent=tuple(extent) if extent is not None else None)
    axes.set_title(f"node {node}", fontsize=9)
    if axis_labels is not None:
        axes.set_xlabel(axis_labels[0], fontsize=7)
        axes.set_ylabel(axis_labels[1], fontsize=7)
        axes.tick_params(labelsize=6)
    else:
        axes.set_xticks([])
        axes.set_yticks([])
    return image


def plot_tree(
    tree: SoftDecisionTree,
    node_maps: torch.Tensor,
    root: int = 0,
    levels: int = LEVELS_PER_PAGE,
    extent: Sequence[float] | None = None,
    axis_labels: tuple[str, str] | None = None,
    map_label: str = "P(go left)",
    cmap: str = "viridis",
    value_range: tuple[float, float] | None = (0.0, 1.0),
    title: str = "Reward tree",
) -> Figure:
    """Draw the subtree under ``root`` down ``levels`` levels of internal nodes, each with its map ``[H, W]``.

    ``node_maps [num_internal, H, W]`` is what each node shows (a routing grid over two features
    with ``extent`` and ``axis_labels``, or a pixel-toggle map).  Leaves show ``Q^l`` as bars over the
    class values with the expected reward in the title; children past the page are named instead.
    """
    require(node_maps.dim() == 3 and node_maps.shape[0] == tree.num_internal, "node_maps",
            f"a tensor [{tree.num_internal}, H, W]", tuple(node_maps.shape))
    require(0 <= root < tree.num_internal, "root", f"an internal node id in [0, {tree.num_internal})", root)
    require_int_at_least(levels, "levels", 1)
    root_level = _level(root)
    root_position = root - (2**root_level - 1)
    internal_rows = min(levels, tree.depth - root_level)
    shows_leaves = root_level + internal_rows == tree.depth
    rows = internal_rows + (1 if shows_leaves else 0)
    widest = 2 ** (rows - 1)
    figure = Figure(figsize=(max(8.0, 1.7 * widest), 2.7 * rows + 0.6), layout="constrained")
    figure.suptitle(title + (f" (subtree under node {root})" if root else ""), fontsize=12)
    # A row per level with a spacer row between levels for the edges. Each level lays out its own slots, so
    # that one level's labels do not widen another's columns.
    levels_grid = figure.add_gridspec(2 * rows - 1, 1, height_ratios=[1.0, EDGE_GAP] * (rows - 1) + [1.0])
    distributions = tree.leaf_distributions().detach()
    rewards = tree.leaf_rewards().detach()
    values = tree.class_values.tolist()
    low, high = value_range if value_range is not None else (float(node_maps.min()), float(node_maps.max()))
    panels: list[list[Axes]] = []
    for row in range(rows):
        count = 2**row
        # Each node's slot is [pad, panel, pad]; the top level also holds the colour bar on its right.
        panel = PANEL_SHARE / widest
        pad = (1.0 / count - panel) / 2
        ratios = [pad, panel, pad] * count if row else [pad, panel, pad / 2, COLORBAR_SHARE, pad / 2 - COLORBAR_SHARE]
        slots = levels_grid[2 * row, 0].subgridspec(1, len(ratios), width_ratios=ratios)
        if row == 0:
            top_slots = slots
        panels.append([])
        for position in range(count):
            axes = figure.add_subplot(slots[0, 3 * position + 1])
            panels[row].append(axes)
            absolute = root_position * count + position
            if row < internal_rows:
                node = 2 ** (root_level + row) - 1 + absolute
                image = _draw_node_map(axes, node, node_maps[node], extent, cmap, (low, high),
                                       axis_labels if count <= 4 or position == 0 else None)
                if row == internal_rows - 1 and not shows_leaves:
                    left, right = 2 * node + 1, 2 * node + 2
                    axes.set_xlabel(f"L: page of node {left}\nR: page of node {right}", fontsize=7)
            else:
                leaf = absolute
                axes.bar(range(len(values)), distributions[leaf].numpy(), color="tab:orange")
                axes.set_xticks(range(len(values)), [f"{v:g}" for v in values], fontsize=7)
                axes.set_ylim(0, 1)
                axes.set_xlabel("reward class", fontsize=7)
                if position == 0:
                    axes.set_ylabel("Q (class probability)", fontsize=7)
                axes.tick_params(labelsize=6)
                axes.set_title(f"leaf {leaf}\nE[r] = {float(rewards[leaf]):.3f}", fontsize=9)
    for row in range(rows - 1):
        for position, parent in enumerate(panels[row]):
            _draw_edge(figure, parent, panels[row + 1][2 * position], "L")
            _draw_edge(figure, parent, panels[row + 1][2 * position + 1], "R")
    figure.colorbar(image, cax=figure.add_subplot(top_slots[0, 3]), label=map_label)
    return figure


def plot_tree_pages(tree: SoftDecisionTree, node_maps: torch.Tensor, **options) -> list[Figure]:
    """The whole tree: one page up to depth 4, else one page per subtree of 4 levels."""
    roots, pages = [0], []
    while roots:
        root = roots.pop(0)
        pages.append(plot_tree(tree, node_maps, root=root, **options))
        next_level = _level(root) + LEVELS_PER_PAGE
        if next_level < tree.depth:
            span = 2**LEVELS_PER_PAGE
            first = (2**next_level - 1) + (root - (2 ** _level(root) - 1)) * span
            roots.extend(range(first, first + span))
    return pages


def plot_effective_tree(
    tree: SoftDecisionTree,
    effective: EffectiveTree,
    node_maps: torch.Tensor,
    extent: Sequence[float] | None = None,
    axis_labels: tuple[str, str] | None = None,
    map_label: str = "P(go left)",
    cmap: str = "viridis",
    value_range: tuple[float, float] | None = (0.0, 1.0),
) -> Figure:
    """Draw the effective tree: its kept nodes with their maps ``node_maps [num_internal, H, W]`` and its (merged)
    leaves with their class distributions, each leaf in a column of its own and each node over its leaves' columns."""
    require(node_maps.dim() == 3 and node_maps.shape[0] == tree.num_internal, "node_maps",
            f"a tensor [{tree.num_internal}, H, W]", tuple(node_maps.shape))
    leaves = effective.leaves()
    spans: dict[int, tuple[int, int, int]] = {}  # id(part) -> (first leaf column, last leaf column, depth)
    counter = iter(range(len(leaves)))

    def place(part: EffectiveNode | EffectiveLeaf, depth: int) -> tuple[int, int]:
        if isinstance(part, EffectiveLeaf):
            column = next(counter)
            first, last = column, column
        else:
            first, _ = place(part.left, depth + 1)
            _, last = place(part.right, depth + 1)
        spans[id(part)] = (first, last, depth)
        return first, last

    place(effective.root, 0)
    rows = max(depth for _, _, depth in spans.values()) + 1
    columns = len(leaves)
    figure = Figure(figsize=(max(6.5, 2.1 * columns), 2.7 * rows + 0.6), layout="constrained")
    figure.suptitle(f"Effective reward tree: {len(effective.nodes())} of {tree.num_internal} nodes, {columns} leaves "
                    "(the full tree: tree_full.png)", fontsize=11)
    # Two grid columns per leaf: a part over leaves a..b takes the two columns centred on them, one leaf wide. One
    # flat grid, not a grid per part: constrained layout slows down sharply with nested grids.
    grid = figure.add_gridspec(2 * rows - 1, 2 * columns, height_ratios=[1.0, EDGE_GAP] * (rows - 1) + [1.0])
    low, high = value_range if value_range is not None else (float(node_maps.min()), float(node_maps.max()))
    values = tree.class_values.tolist()
    distributions = tree.leaf_distributions().detach()
    image = None

    def panel(part: EffectiveNode | EffectiveLeaf) -> Axes:
        first, last, depth = spans[id(part)]
        return figure.add_subplot(grid[2 * depth, first + last:first + last + 2])

    def draw(part: EffectiveNode | EffectiveLeaf) -> Axes:
        nonlocal image
        axes = panel(part)
        if isinstance(part, EffectiveNode):
            image = _draw_node_map(axes, part.node, node_maps[part.node], extent, cmap, (low, high), axis_labels)
            for child, side in ((part.left, "L"), (part.right, "R")):
                _draw_edge(figure, axes, draw(child), side)
        else:
            mix = distributions[list(part.leaves)].mean(0)
            axes.bar(range(len(values)), mix.numpy(), color="tab:orange")
            axes.set_xticks(range(len(values)), [f"{v:g}" for v in values], fontsize=6)
            axes.set_ylim(0, 1)
            axes.tick_params(labelsize=6)
            name = f"leaf {part.leaves[0]}" if len(part.leaves) == 1 else "leaves " + "+".join(map(str, part.leaves))
            axes.set_title(f"{name}\nhard r = {values[part.hard_class]:g}", fontsize=8)
        return axes

    root = draw(effective.root)
    if image is not None:
        # An inset beside the root: a colour bar that steals space from one panel of the flat grid collapses it.
        bar = root.inset_axes((1.06, 0.0, 0.06, 1.0))
        bar.set_in_layout(False)
        figure.colorbar(image, cax=bar, label=map_label)
    return figure
