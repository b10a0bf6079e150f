"""Figures of a trained reward: per-node maps, reward maps, per-class rewards and the returns scatter."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from matplotlib.figure import Figure

from ddt_lightning.checks import require
from ddt_lightning.metrics import spearman


def _grid_shape(count: int) -> tuple[int, int]:
    columns = min(count, 4)
    return math.ceil(count / columns), columns


def plot_node_maps(
    maps: torch.Tensor,
    title: str,
    colorbar_label: str,
    cmap: str = "RdBu_r",
    symmetric: bool = True,
    value_range: tuple[float, float] | None = None,
    extent: Sequence[float] | None = None,
    axis_labels: tuple[str, str] | None = None,
    points: torch.Tensor | None = None,
    titles: Sequence[str] | None = None,
    node_points: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None,
) -> Figure:
    """One heatmap per node from ``maps [K, H, W]``, each with a colour bar; ``points [N, 2]`` are overlaid, and per
    node ``node_points[k]`` (its prototypes going left and right, ``[n, 2]`` each) as blue and red markers."""
    require(maps.dim() == 3, "maps", "a tensor [num_nodes, H, W]", tuple(maps.shape))
    rows, columns = _grid_shape(maps.shape[0])
    figure = Figure(figsize=(max(4.2 * columns, 6.5), 3.6 * rows + 0.4), layout="constrained")
    figure.suptitle(title)
    grid = figure.subplots(rows, columns, squeeze=False)
    for node in range(rows * columns):
        axes = grid[node // columns][node % columns]
        if node >= maps.shape[0]:
            axes.set_axis_off()
            continue
        values = maps[node].detach()
        if value_range is not None:
            low, high = value_range
        elif symmetric:
            bound = float(values.abs().max()) or 1.0
            low, high = -bound, bound
        else:
            low, high = float(values.min()), float(values.max())
        # Feature grids fill the panel (origin bottom); images keep square pixels with row 0 on top.
        image = axes.imshow(values.numpy(), origin="lower" if extent is not None else "upper",
                            aspect="auto" if extent is not None else "equal",
                            cmap=cmap, vmin=low, vmax=high, extent=tuple(extent) if extent is not None else None)
        if points is not None:
            axes.scatter(points[:, 0].numpy(), points[:, 1].numpy(), s=2, c="white", edgecolors="black",
                         linewidths=0.2, alpha=0.5, label="training states")
        if node_points is not None:
            for (side_points, colour, label) in zip(node_points[node], ("tab:blue", "tab:red"),
                                                    ("most surely left", "most surely right")):
                axes.scatter(side_points[:, 0].numpy(), side_points[:, 1].numpy(), s=18, c=colour, marker="x",
                             linewidths=1.2, label=label)
        if axis_labels is not None:
            axes.set_xlabel(axis_labels[0])
            axes.set_ylabel(axis_labels[1])
        else:
            axes.set_xticks([])
            axes.set_yticks([])
        axes.set_title(titles[node] if titles is not None else f"node {node}", fontsize=9)
        figure.colorbar(image, ax=axes, label=colorbar_label)
    handles, labels = grid[0][0].get_legend_handles_labels()
    if handles:  # one key for every panel: the markers mean the same in each
        figure.legend(handles, labels, loc="outside lower center", ncols=len(handles), fontsize=8)
    return figure


#: A toggle map whose largest |change of P(left)| is below this says nothing: it is marked blank.
BLANK_TOGGLE = 0.01


def toggle_titles(maps: torch.Tensor, removed: dict[int, str] | None = None) -> list[str]:
    """Each node's title with its map's largest |Δp| (its colour scale's range), ``blank`` below 0.01; a node the
    effective tree removes says why (``removed``: :meth:`EffectiveTree.removed`)."""
    largest = maps.flatten(1).abs().max(1).values.tolist()
    removed = removed or {}
    titles = []
    for node, value in enumerate(largest):
        title = f"node {node}: blank (max |Δp| {value:.3f})" if value < BLANK_TOGGLE else \
            f"node {node} (max |Δp| {value:.3f})"
        if node in removed:
            title += f"\nremoved: {removed[node]}"  # a line of its own: it would overrun the map's width
        titles.append(title)
    return titles


def plot_pixel_toggle_maps(maps: torch.Tensor, baseline: str = "the mean training image",
                           removed: dict[int, str] | None = None) -> Figure:
    """The paper's pixel-toggle heatmap per node ``[K, H, W]``: P(left | pixel on) − P(left | pixel off), each node on
    its own colour scale, its range in the title (and, for a node the effective tree removes, why)."""
    return plot_node_maps(maps, f"Pixel toggle per node, on {baseline}", "P(left | on) − P(left | off)",
                          titles=toggle_titles(maps, removed))


def plot_prototype_images(images: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                          nodes: Sequence[int] | None = None) -> Figure:
    """Per node (a row), the images ``[N, C, H, W]`` at ``left [num_internal, k]`` then at ``right``: the states that
    reach it with the most mass and go most surely left, and most surely right."""
    nodes = list(range(left.shape[0])) if nodes is None else list(nodes)
    count = left.shape[1]
    figure = Figure(figsize=(0.75 * (2 * count + 1) + 1.2, 0.85 * len(nodes) + 0.8), layout="constrained")
    figure.suptitle("Prototypes per node: most surely left | most surely right")
    grid = figure.subplots(len(nodes), 2 * count + 1, squeeze=False)
    for row, node in enumerate(nodes):
        ids = [*left[node].tolist(), None, *right[node].tolist()]
        for column, index in enumerate(ids):
            axes = grid[row][column]
            axes.set_xticks([])
            axes.set_yticks([])
            if index is None:
                axes.set_axis_off()
                continue
            axes.imshow(images[index].mean(0).numpy(), cmap="gray")
            for spine in axes.spines.values():
                spine.set_color("tab:blue" if column < count else "tab:red")
        grid[row][0].set_ylabel(f"node {node}", fontsize=8)
    return figure


def plot_weight_maps(maps: torch.Tensor) -> Figure:
    """Each node's signed weights laid out as the image ``[K, H, W]``, on a diverging colour map."""
    return plot_node_maps(maps, "Signed node weights (left when weights · x + bias > 0)", "weight")


def plot_routing_maps(maps: torch.Tensor, x_axis: torch.Tensor, y_axis: torch.Tensor,
                      feature_names: tuple[str, str], points: torch.Tensor | None = None,
                      prototypes: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None) -> Figure:
    """P(left) of each node over a grid of two features ``[K, len(y), len(x)]``, training states overlaid, and each
    node's prototypes (``[n, 2]`` going most surely left, and right) marked."""
    extent = (float(x_axis[0]), float(x_axis[-1]), float(y_axis[0]), float(y_axis[-1]))
    return plot_node_maps(maps, "Routing probability per node (other features at their median)", "P(go left)",
                          cmap="viridis", value_range=(0.0, 1.0), extent=extent, axis_labels=feature_names,
                          points=points, node_points=prototypes)


Window = tuple[float, float, float, float]  # x low, x high, y low, y high


def widened(box: Window, margin: float, within: Window) -> Window:
    """``box`` widened by ``margin`` of its width and height on each side, kept inside ``within``."""
    width, height = box[1] - box[0], box[3] - box[2]
    return (max(box[0] - margin * width, within[0]), min(box[1] + margin * width, within[1]),
            max(box[2] - margin * height, within[2]), min(box[3] + margin * height, within[3]))


def true_region_window(points: torch.Tensor, true: torch.Tensor, within: Window, margin: float = 1.0
                       ) -> Window | None:
    """The box of the states ``points [N, 2]`` where the true reward ``true [N]`` is non-zero, widened by ``margin``
    of its size on each side (so what the learned reward does at its edges shows), inside ``within``."""
    inside = points[true != 0]
    if inside.shape[0] == 0:
        return None
    box = (float(inside[:, 0].min()), float(inside[:, 0].max()), float(inside[:, 1].min()), float(inside[:, 1].max()))
    return widened(box, margin, within)


def zoom_window(x_axis: torch.Tensor, y_axis: torch.Tensor, soft: torch.Tensor, true: torch.Tensor | None,
                margin: float = 0.25, change: float = 0.05) -> Window | None:
    """Where a reward map is worth reading: the box around the cells where the learned reward changes (a step of more
    than ``change`` of its range to a neighbour) and where the true reward is non-zero, widened by ``margin`` of its
    size and kept inside the grid; ``None`` when that is (nearly) the whole grid."""
    values = soft.detach().double()
    spread = float(values.max() - values.min())
    marked = torch.zeros_like(values, dtype=torch.bool)
    if spread > 0:
        steps_x = (values[:, 1:] - values[:, :-1]).abs() > change * spread
        steps_y = (values[1:, :] - values[:-1, :]).abs() > change * spread
        marked[:, 1:] |= steps_x
        marked[:, :-1] |= steps_x
        marked[1:, :] |= steps_y
        marked[:-1, :] |= steps_y
    if true is not None:
        marked |= true.detach() != 0
    if not marked.any():
        return None
    rows, columns = torch.nonzero(marked, as_tuple=True)
    full = (float(x_axis[0]), float(x_axis[-1]), float(y_axis[0]), float(y_axis[-1]))
    box = widened((float(x_axis[columns.min()]), float(x_axis[columns.max()]), float(y_axis[rows.min()]),
                   float(y_axis[rows.max()])), margin, full)
    if (box[1] - box[0]) > 0.9 * (full[1] - full[0]) and (box[3] - box[2]) > 0.9 * (full[3] - full[2]):
        return None
    return box


def plot_reward_maps(soft: torch.Tensor, hard: torch.Tensor | None, true: torch.Tensor | None, x_axis: torch.Tensor,
                     y_axis: torch.Tensor, feature_names: tuple[str, str],
                     value_range: tuple[float, float] | None = None,
                     zoom: tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, torch.Tensor, torch.Tensor]
                     | None = None) -> Figure:
    """Learned soft, learned hard and true reward over the same grid ``[len(y), len(x)]``, side by side.

    ``hard`` and ``true`` are left out when ``None``. All panels share ``value_range``; without one,
    each panel spans its own values (a learned reward's scale is arbitrary). The true reward's region (where it is
    at least half its largest value) is outlined on the learned panels. ``zoom`` (soft, hard, true, x axis, y axis
    of a grid over a smaller window) adds that view as the first row, the full range below it.
    """
    views = ([("zoomed to where the reward changes", *zoom)] if zoom is not None else []) + [
        ("over the range the data covers", soft, hard, true, x_axis, y_axis)]
    names = ["learned soft reward", "learned hard reward", "true reward"]
    columns = sum(values is not None for values in (soft, hard, true))
    figure = Figure(figsize=(4.6 * columns, 4.0 * len(views)), layout="constrained")
    figure.suptitle("Reward maps (other features at their median)" + (
        "; the true reward's region outlined" if true is not None else ""))
    grid = figure.subplots(len(views), columns, squeeze=False)
    for row, (view, *maps, xs, ys) in enumerate(views):
        extent = (float(xs[0]), float(xs[-1]), float(ys[0]), float(ys[-1]))
        panels = [(name, values) for name, values in zip(names, maps) if values is not None]
        true_map = maps[2]
        for axes, (title, values) in zip(grid[row], panels):
            low, high = value_range if value_range is not None else (None, None)
            image = axes.imshow(values.detach().numpy(), origin="lower", aspect="auto", extent=extent, cmap="magma",
                                vmin=low, vmax=high)
            if true_map is not None and title != "true reward" and float(true_map.max()) > float(true_map.min()):
                level = 0.5 * (float(true_map.max()) + float(true_map.min()))
                axes.contour(xs.numpy(), ys.numpy(), true_map.detach().double().numpy(), levels=[level],
                             colors="cyan", linewidths=1.2)
            axes.set_title(f"{title}, {view}", fontsize=9)
            axes.set_xlabel(feature_names[0])
            axes.set_ylabel(feature_names[1])
            figure.colorbar(image, ax=axes, label="reward")
    return figure


def plot_class_rewards(labels: torch.Tensor, learned: torch.Tensor, true: torch.Tensor | None = None) -> Figure:
    """Mean learned reward per class (e.g. digit) of states ``[S]``, beside the mean true reward."""
    classes = torch.unique(labels)
    learned_means = torch.stack([learned[labels == c].double().mean() for c in classes])
    figure = Figure(figsize=(max(5.0, 0.7 * len(classes) + 2), 3.8), layout="constrained")
    axes = figure.subplots()
    positions = torch.arange(len(classes)).double()
    width = 0.4 if true is not None else 0.7
    axes.bar((positions - (width / 2 if true is not None else 0)).numpy(), learned_means.numpy(), width,
             label="learned (mean)")
    if true is not None:
        true_means = torch.stack([true[labels == c].double().mean() for c in classes])
        axes.bar((positions + width / 2).numpy(), true_means.numpy(), width, label="true (mean)")
    axes.set_xticks(positions.numpy(), [str(int(c)) for c in classes])
    axes.set_xlabel("class")
    axes.set_ylabel("mean reward")
    axes.set_title("Mean learned reward per class")
    axes.legend()
    return figure


def plot_returns_scatter(predicted: torch.Tensor, true: torch.Tensor) -> Figure:
    """Predicted against true returns of held-out trajectories ``[N]``, Spearman's rho in the title."""
    figure = Figure(figsize=(5.0, 4.4), layout="constrained")
    axes = figure.subplots()
    axes.scatter(true.double().numpy(), predicted.double().numpy(), s=12, alpha=0.7)
    axes.set_xlabel("true return")
    axes.set_ylabel("predicted return")
    axes.set_title(f"Held-out returns: Spearman ρ = {spearman(predicted, true):.3f}")
    return figure
