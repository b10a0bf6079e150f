"""The tree diagram (the paper's Figure 3 style): node heatmaps in place, leaf bar charts, edges marked L and R."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ddt_lightning.checks import require, require_int_at_least
from ddt_lightning.tree import SoftDecisionTree

# Levels of internal nodes drawn on one page; deeper trees continue on one page per subtree.
LEVELS_PER_PAGE = 4


def _level(node: int) -> int:
    return int(math.floor(math.log2(node + 1)))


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
    figure = Figure(figsize=(max(8.0, 1.7 * widest), 2.7 * rows + 0.6), layout=None)
    figure.suptitle(title + (f" (subtree under node {root})" if root else ""), fontsize=12)
    row_height = 0.88 / rows
    distributions = tree.leaf_distributions().detach()
    rewards = tree.leaf_rewards().detach()
    values = tree.class_values.tolist()
    low, high = value_range if value_range is not None else (float(node_maps.min()), float(node_maps.max()))
    centres: dict[tuple[int, int], tuple[float, float, float]] = {}
    image = None
    for row in range(rows):
        count = 2**row
        width = min(0.6 * 0.82 / count, 0.2)
        height = row_height * 0.55
        top = 0.9 - row * row_height
        for position in range(count):
            centre_x = 0.05 + (position + 0.5) / count * 0.82
            axes = figure.add_axes((centre_x - width / 2, top - height, width, height))
            centres[(row, position)] = (centre_x, top, top - height)
            absolute = root_position * count + position
            if row < internal_rows:
                node = 2 ** (root_level + row) - 1 + absolute
                # A grid over features has its origin at the bottom; an image has row 0 at the top.
                image = axes.imshow(node_maps[node].detach().numpy(), origin="lower" if extent is not None else "upper",
                                    aspect="auto" if extent is not None else "equal", cmap=cmap,
                                    vmin=low, vmax=high, extent=tuple(extent) if extent is not None else None)
                axes.set_title(f"node {node}", fontsize=9)
                if axis_labels is not None and (count <= 4 or position == 0):
                    axes.set_xlabel(axis_labels[0], fontsize=7)
                    axes.set_ylabel(axis_labels[1], fontsize=7)
                    axes.tick_params(labelsize=6)
                else:
                    axes.set_xticks([])
                    axes.set_yticks([])
                if row == internal_rows - 1 and not shows_leaves:
                    left, right = 2 * node + 1, 2 * node + 2
                    axes.set_xlabel(f"L: page of node {left}   R: page of node {right}", fontsize=7)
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
        for position in range(2**row):
            parent_x, _, parent_bottom = centres[(row, position)]
            for side, child in (("L", 2 * position), ("R", 2 * position + 1)):
                child_x, child_top, _ = centres[(row + 1, child)]
                gap = row_height * 0.45  # between a row's axes and the next row's
                start_y = parent_bottom - 0.35 * gap  # below the parent's axis label
                end_y = child_top + (0.3 if shows_leaves and row + 1 == rows - 1 else 0.2) * gap  # above the title
                figure.add_artist(Line2D([parent_x, child_x], [start_y, end_y], transform=figure.transFigure,
                                         color="0.4", linewidth=1))
                figure.text((parent_x + child_x) / 2, (start_y + end_y) / 2, side, fontsize=9, ha="center",
                            va="center", color="tab:blue" if side == "L" else "tab:red", fontweight="bold")
    if image is not None:
        colorbar_axes = figure.add_axes((0.9, 0.3, 0.012, 0.5))
        figure.colorbar(image, cax=colorbar_axes, label=map_label)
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
