"""Write every diagnostic of a trained tree to a folder: figures, rules, tree.json and the alignment report."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from matplotlib.figure import Figure

from ddt_lightning.checks import require
from ddt_lightning.diagnostics.alignment import (
    alignment_report,
    headline_metrics,
    held_out_data,
    held_out_returns,
    report_markdown,
)
from ddt_lightning.diagnostics.node_maps import feature_grid, pixel_toggle_maps, routing_grids, weight_maps
from ddt_lightning.diagnostics.plots import (
    plot_class_rewards,
    plot_pixel_toggle_maps,
    plot_returns_scatter,
    plot_reward_maps,
    plot_routing_maps,
    plot_weight_maps,
)
from ddt_lightning.diagnostics.rules import rules_text, save_tree_json
from ddt_lightning.diagnostics.tree_diagram import plot_tree_pages
from ddt_lightning.tree import SoftDecisionTree

# Training states drawn over the routing maps (more only hide the map).
MAX_OVERLAY_POINTS = 2000


@dataclass(frozen=True)
class Diagnostics:
    """What :func:`write_diagnostics` produced: file paths relative to the folder, headline metrics, the rules."""

    files: list[str]
    metrics: dict[str, float]
    rules: str
    report: dict[str, Any]


def _save(figure: Figure, folder: Path, name: str, files: list[str]) -> None:
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    files.append(name)


@torch.no_grad()
def write_diagnostics(
    tree: SoftDecisionTree,
    datamodule: Any,
    out_dir: str | Path,
    map_features: tuple[int, int] = (0, 1),
    resolution: int = 120,
    gamma: float = 0.99,
) -> Diagnostics:
    """Write figures under ``figures/``, ``tree.txt``, ``tree.json`` and ``alignment/report.{json,md}``.

    ``datamodule`` is the :class:`~ddt_lightning.data.PreferenceDataModule` the tree was trained on;
    held-out numbers use its test split.  ``map_features`` picks the two features of the 2-D maps
    for low-dimensional inputs.
    """
    tree = tree.eval()
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    data = held_out_data(datamodule)
    states = data.trajectories.states
    state_shape = data.trajectories.state_shape
    names = data.feature_names
    train = states[data.train_states]
    files: list[str] = []

    flat_train = train.flatten(1)
    mean, std = flat_train.mean(0), flat_train.std(0)
    rules = rules_text(tree, names, mean, std)
    (folder / "tree.txt").write_text(rules)
    save_tree_json(folder / "tree.json", tree, feature_names=names, feature_mean=mean, feature_std=std)
    files += ["tree.txt", "tree.json"]

    if len(state_shape) == 3:
        baseline = train.mean(0)
        toggles = pixel_toggle_maps(tree, baseline, on_value=float(train.max()), off_value=float(train.min()))
        bound = float(toggles.abs().max()) or 1.0
        pages = plot_tree_pages(tree, toggles, map_label="P(left | pixel on) − P(left | off)", cmap="RdBu_r",
                                value_range=(-bound, bound))
        _save(plot_pixel_toggle_maps(toggles), folder, "figures/pixel_toggle.png", files)
        _save(plot_weight_maps(weight_maps(tree, state_shape)), folder, "figures/weight_maps.png", files)
        labels = datamodule.state_labels
        if labels is not None:
            ids = data.test_states
            true = data.state_true_reward[ids] if data.state_true_reward is not None else None
            _save(plot_class_rewards(labels[ids], tree(states[ids].flatten(1)), true), folder,
                  "figures/class_rewards.png", files)
    else:
        require(len(state_shape) == 1, "state_shape", "a vector (D,) or an image (C, H, W)", state_shape)
        pages = []
        if state_shape[0] >= 2:
            first, second = map_features
            x_axis, y_axis, grid = feature_grid(train, (first, second), resolution)
            maps = routing_grids(tree, grid)
            axis_names = (names[first], names[second])
            overlay = train[torch.randperm(train.shape[0], generator=torch.Generator().manual_seed(0))
                            [:MAX_OVERLAY_POINTS]][:, [first, second]]
            extent = (float(x_axis[0]), float(x_axis[-1]), float(y_axis[0]), float(y_axis[-1]))
            pages = plot_tree_pages(tree, maps, extent=extent, axis_labels=axis_names)
            _save(plot_routing_maps(maps, x_axis, y_axis, axis_names, overlay), folder, "figures/routing_maps.png",
                  files)
            true_grid = datamodule.true_state_reward(grid)
            values = tree.class_values
            _save(plot_reward_maps(tree(grid), tree.hard_reward(grid), true_grid, x_axis, y_axis, axis_names,
                                   (float(values.min()), float(values.max()))), folder, "figures/reward_maps.png",
                  files)
    for page, figure in enumerate(pages):
        _save(figure, folder, "figures/tree.png" if page == 0 else f"figures/tree_page{page}.png", files)

    if data.state_true_reward is not None:
        _save(plot_returns_scatter(*held_out_returns(tree, data)), folder, "figures/returns_scatter.png", files)

    true_reward = datamodule.true_state_reward if len(state_shape) == 1 else None
    report = alignment_report(tree, data, true_reward, gamma=gamma)
    (folder / "alignment").mkdir(exist_ok=True)
    (folder / "alignment/report.json").write_text(json.dumps(report, indent=1))
    (folder / "alignment/report.md").write_text(report_markdown(report))
    files += ["alignment/report.json", "alignment/report.md"]
    return Diagnostics(files, headline_metrics(report), rules, report)
