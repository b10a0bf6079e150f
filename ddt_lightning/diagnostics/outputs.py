"""Write every diagnostic of a trained reward network to a folder: figures, the alignment report and tree files.

Figures that read the reward itself (reward maps, returns, per-class rewards) are drawn for any
:class:`~ddt_lightning.reward_nets.RewardNet`. Those that read a tree's nodes (the tree diagram,
routing, pixel-toggle and weight maps) and the tree files (``tree.txt``, ``tree.json``) need a
:class:`~ddt_lightning.tree.SoftDecisionTree`; for another network they are skipped with one note.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from matplotlib.figure import Figure

from ddt_lightning.checks import require
from ddt_lightning.diagnostics.alignment import (
    alignment_report, headline_metrics, held_out_returns, training_effective_tree,
)
from ddt_lightning.diagnostics.effective import EffectiveTree, effective_to_dict
from ddt_lightning.diagnostics.held_out import HeldOutData, held_out_data
from ddt_lightning.diagnostics.markdown import report_markdown
from ddt_lightning.diagnostics.node_maps import (
    boundary_pixel_toggle_maps, feature_grid, node_prototypes, require_map_features, routing_grids, weight_maps,
)
from ddt_lightning.diagnostics.plots import (
    plot_class_rewards,
    plot_pixel_toggle_maps,
    plot_prototype_images,
    plot_returns_scatter,
    plot_reward_maps,
    plot_routing_maps,
    plot_weight_maps,
    true_region_window,
    zoom_window,
)
from ddt_lightning.diagnostics.routing_table import plot_routing_table, routing_table
from ddt_lightning.diagnostics.rules import rules_text, save_tree_json
from ddt_lightning.diagnostics.tree_diagram import plot_effective_tree, plot_tree_pages
from ddt_lightning.reward_nets import RewardNet
from ddt_lightning.tree import SoftDecisionTree

# Training states drawn over the routing maps (more only hide the map).
MAX_OVERLAY_POINTS = 2000


def tree_only_note(net: RewardNet) -> str:
    """The one line that says which diagnostics a network that is not a tree goes without."""
    return (f"Tree figures, rules and tree.json need a SoftDecisionTree; {type(net).__name__} is not one, "
            "so they are skipped.")


@dataclass(frozen=True)
class Diagnostics:
    """What :func:`write_diagnostics` produced.

    Attributes:
        files: paths of the written files, relative to the folder.
        metrics: the headline numbers as ``test/*`` metrics.
        rules: the tree as text (``tree.txt``); empty for a network that is not a tree.
        report: the alignment report (``alignment/report.json``).
        notes: one line per diagnostic that was skipped, and why.
    """

    files: list[str]
    metrics: dict[str, float]
    rules: str
    report: dict[str, Any]
    notes: tuple[str, ...] = ()


def _tree_figures(tree: SoftDecisionTree, effective: EffectiveTree, maps: torch.Tensor, **options: Any
                  ) -> Iterator[tuple[str, Figure]]:
    """The effective tree (``tree.png``), then the full tree's pages (``tree_full*.png``)."""
    yield "figures/tree.png", plot_effective_tree(tree, effective, maps, **options)
    for page, figure in enumerate(plot_tree_pages(tree, maps, **options)):
        yield ("figures/tree_full.png" if page == 0 else f"figures/tree_full_page{page}.png"), figure


@torch.no_grad()
def _image_figures(net: RewardNet, datamodule: Any, data: HeldOutData, effective: EffectiveTree | None
                   ) -> Iterator[tuple[str, Figure]]:
    """Pixel-toggle and weight maps and the tree diagram (a tree only), and the mean reward per class."""
    states = data.trajectories.states
    train = states[data.train_states]
    if isinstance(net, SoftDecisionTree):
        toggles = boundary_pixel_toggle_maps(net, train, on_value=float(train.max()), off_value=float(train.min()))
        yield "figures/pixel_toggle.png", plot_pixel_toggle_maps(toggles, "the images nearest each node's boundary",
                                                                 None if effective is None
                                                                 else effective.removed(net.num_internal))
        left, right = node_prototypes(net, train)
        yield "figures/prototypes.png", plot_prototype_images(train, left, right)
        yield "figures/weight_maps.png", plot_weight_maps(weight_maps(net, data.trajectories.state_shape))
        bound = float(toggles.abs().max()) or 1.0
        yield from _tree_figures(net, effective, toggles, map_label="P(left | pixel on) − P(left | off)",
                                 cmap="RdBu_r", value_range=(-bound, bound))
    labels = datamodule.state_labels
    if labels is not None:
        ids = data.test_states
        true = data.state_true_reward[ids] if data.state_true_reward is not None else None
        yield "figures/class_rewards.png", plot_class_rewards(labels[ids], net(states[ids].flatten(1)), true)


@torch.no_grad()
def _map_figures(net: RewardNet, datamodule: Any, data: HeldOutData, effective: EffectiveTree | None,
                 map_features: tuple[int, int], resolution: int) -> Iterator[tuple[str, Figure]]:
    """Maps over two features: routing maps and the tree diagram (a tree only), and the reward maps."""
    train = data.trajectories.states[data.train_states]
    require_map_features(map_features, train.shape[1])
    first, second = map_features
    x_axis, y_axis, grid = feature_grid(train, (first, second), resolution)
    axis_names = (data.feature_names[first], data.feature_names[second])
    full = (float(x_axis[0]), float(x_axis[-1]), float(y_axis[0]), float(y_axis[-1]))  # the grid's extent
    value_range = None
    if isinstance(net, SoftDecisionTree):
        maps = routing_grids(net, grid)
        overlay = train[torch.randperm(train.shape[0], generator=torch.Generator().manual_seed(0))
                        [:MAX_OVERLAY_POINTS]][:, [first, second]]
        left, right = node_prototypes(net, train)
        prototypes = [(train[left[node]][:, [first, second]], train[right[node]][:, [first, second]])
                      for node in range(net.num_internal)]
        yield "figures/routing_maps.png", plot_routing_maps(maps, x_axis, y_axis, axis_names, overlay, prototypes)
        yield from _tree_figures(net, effective, maps, extent=full, axis_labels=axis_names)
        value_range = (float(net.class_values.min()), float(net.class_values.max()))
    soft = net(grid)
    hard = net.hard_reward(grid) if net.has_hard_reward else None
    true = datamodule.true_state_reward(grid)
    zoom = None
    # Around the true reward's region when it is known (where the learned reward should change), else around
    # where the learned reward changes.
    train_true = datamodule.true_state_reward(train)
    window = true_region_window(train[:, [first, second]], train_true, full) if train_true is not None else None
    window = window or zoom_window(x_axis, y_axis, soft, true)
    if window is not None:
        zoom_x, zoom_y, zoom_grid = feature_grid(train, (first, second), resolution, window=window)
        zoom = (net(zoom_grid), net.hard_reward(zoom_grid) if net.has_hard_reward else None,
                datamodule.true_state_reward(zoom_grid), zoom_x, zoom_y)
    yield "figures/reward_maps.png", plot_reward_maps(soft, hard, true, x_axis, y_axis, axis_names, value_range,
                                                      zoom)


def diagnostic_figures(
    net: RewardNet,
    datamodule: Any,
    data: HeldOutData | None = None,
    map_features: tuple[int, int] = (0, 1),
    resolution: int = 120,
    effective: EffectiveTree | None = None,
) -> Iterator[tuple[str, Figure]]:
    """Every figure of the diagnostics, one at a time, as ``(path under the folder, figure)``.

    ``data`` is :func:`held_out_data` of ``datamodule`` (collected here when not given), and ``effective`` a tree's
    :func:`training_effective_tree` (found here when not given).  Vector states get maps over the two
    ``map_features``; image states ``(C, H, W)`` get per-pixel maps.
    """
    net = net.eval()
    data = held_out_data(datamodule) if data is None else data
    if isinstance(net, SoftDecisionTree) and effective is None:
        effective = training_effective_tree(net, data)
    state_shape = data.trajectories.state_shape
    require(len(state_shape) in (1, 3), "state_shape", "a vector (D,) or an image (C, H, W)", state_shape)
    if len(state_shape) == 3:
        yield from _image_figures(net, datamodule, data, effective)
    elif state_shape[0] >= 2:
        yield from _map_figures(net, datamodule, data, effective, map_features, resolution)
    labels = datamodule.state_labels
    if isinstance(net, SoftDecisionTree) and labels is not None:
        yield "figures/routing_table.png", _routing_table_figure(net, data, labels, effective)
    if data.state_true_reward is not None:
        with torch.no_grad():
            yield "figures/returns_scatter.png", plot_returns_scatter(*held_out_returns(net, data))


def _routing_table_figure(tree: SoftDecisionTree, data: HeldOutData, labels: torch.Tensor,
                          effective: EffectiveTree) -> Figure:
    """Which classes each kept node of the effective tree sends left, and each leaf's class mix (training states)."""
    train = data.trajectories.states[data.train_states].flatten(1)
    kept = sorted(node.node for node in effective.nodes())
    return plot_routing_table(routing_table(tree, train, labels[data.train_states]), kept or None)


def _write_tree_files(tree: SoftDecisionTree, data: HeldOutData, effective: EffectiveTree, folder: Path) -> str:
    """Write ``tree.txt`` (the effective tree on the training states), ``tree_full.txt``, ``tree.json`` (the full
    tree, which rebuilds a SoftDecisionTree) and ``tree_effective.json``; return the rules of ``tree.txt``."""
    train = data.trajectories.states[data.train_states].flatten(1)
    mean, std = train.mean(0), train.std(0)
    rules = rules_text(tree, data.feature_names, mean, std, effective=effective)
    (folder / "tree.txt").write_text(rules)
    (folder / "tree_full.txt").write_text(rules_text(tree, data.feature_names, mean, std))
    save_tree_json(folder / "tree.json", tree, feature_names=data.feature_names, feature_mean=mean, feature_std=std)
    (folder / "tree_effective.json").write_text(json.dumps(effective_to_dict(tree, effective), indent=1))
    return rules


@torch.no_grad()
def write_diagnostics(
    net: RewardNet,
    datamodule: Any,
    out_dir: str | Path,
    map_features: tuple[int, int] = (0, 1),
    resolution: int = 120,
    gamma: float = 0.99,
) -> Diagnostics:
    """Write figures under ``figures/``, ``alignment/report.{json,md}`` and, for a tree, ``tree.txt`` and ``tree.json``.

    ``datamodule`` is the :class:`~ddt_lightning.data.PreferenceDataModule` the network was trained
    on; held-out numbers use its test split.  ``map_features`` picks the two features of the 2-D
    maps for low-dimensional inputs.
    """
    net = net.eval()
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    data = held_out_data(datamodule)
    files: list[str] = []
    rules, notes = "", ()
    effective = training_effective_tree(net, data) if isinstance(net, SoftDecisionTree) else None
    if effective is not None:
        rules = _write_tree_files(net, data, effective, folder)
        files += ["tree.txt", "tree_full.txt", "tree.json", "tree_effective.json"]
    else:
        notes = (tree_only_note(net),)

    for name, figure in diagnostic_figures(net, datamodule, data, map_features, resolution, effective):
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        # Constrained layout places every label inside the figure, so the saved PNG is the figure as drawn.
        figure.savefig(path, dpi=100)
        files.append(name)

    true_reward = datamodule.true_state_reward if len(data.trajectories.state_shape) == 1 else None
    report = alignment_report(net, data, true_reward, gamma=gamma, effective=effective)
    if notes:
        report["notes"] = list(notes)
    (folder / "alignment").mkdir(exist_ok=True)
    (folder / "alignment/report.json").write_text(json.dumps(report, indent=1))
    (folder / "alignment/report.md").write_text(report_markdown(report))
    files += ["alignment/report.json", "alignment/report.md"]
    return Diagnostics(files, headline_metrics(report), rules, report, notes)
