"""Which classes go where: for states with class labels (MNIST digits, or any data module's ``state_labels``),
each node's share of every class's path mass sent left, and each leaf's class mix.

This is the table a person reads to say "node 0 sends 0, 2, 4, 6 and 8 left".
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ddt_lightning.checks import require
from ddt_lightning.tree import SoftDecisionTree


@dataclass(frozen=True)
class RoutingTable:
    """Per class: ``left_share [num_internal, C]`` (the share of the class's path mass at a node that goes left),
    ``mass [num_internal, C]`` (that path mass) and ``leaf_mix [num_leaves, C]`` (each leaf's class shares)."""

    classes: list[int]
    left_share: torch.Tensor
    mass: torch.Tensor
    leaf_mix: torch.Tensor

    def sent_left(self, node: int, at_least: float = 0.5) -> list[int]:
        """The classes node ``node`` sends left (a share of at least ``at_least`` of their mass there)."""
        return [c for c, share in zip(self.classes, self.left_share[node].tolist()) if share >= at_least]


@torch.no_grad()
def routing_table(tree: SoftDecisionTree, states: torch.Tensor, labels: torch.Tensor) -> RoutingTable:
    """The routing table of ``tree`` on ``states [N, ...]`` with class ``labels [N]``."""
    flat = states.reshape(states.shape[0], -1)
    require(labels.shape == (flat.shape[0],), "labels", f"one per state ({flat.shape[0]})", tuple(labels.shape))
    classes = torch.unique(labels)
    one_hot = (labels[:, None] == classes[None, :]).double()  # [N, C]
    path = tree.path_probs(flat).double()
    reach = tree.node_reach(path)  # [N, I]
    left = tree.routing_probs(flat).double()
    mass = reach.T @ one_hot  # [I, C]
    # A tiny mass (saturated routing upstream) still has its shares; only 0 mass has none (0).
    left_share = torch.where(mass > 0, (reach * left).T @ one_hot / mass, 0.0)
    leaf_mass = path.T @ one_hot  # [L, C]
    leaf_total = leaf_mass.sum(1, keepdim=True)
    leaf_mix = torch.where(leaf_total > 0, leaf_mass / leaf_total, 0.0)
    return RoutingTable([int(c) for c in classes], left_share.float(), mass.float(), leaf_mix.float())


def plot_routing_table(table: RoutingTable, nodes: list[int] | None = None):
    """Two heatmaps: per node (the effective tree's kept nodes by default: ``nodes``), each class's share sent left;
    per leaf, the class mix that arrives there."""
    from matplotlib.figure import Figure

    nodes = list(range(table.left_share.shape[0])) if nodes is None else nodes
    leaves = table.leaf_mix.shape[0]
    figure = Figure(figsize=(max(6.0, 0.55 * len(table.classes) + 3), 1.2 + 0.42 * (len(nodes) + leaves)),
                    layout="constrained")
    top, bottom = figure.subplots(2, 1, height_ratios=[max(len(nodes), 1), leaves])
    for axes, values, rows, title, cmap in (
            (top, table.left_share[nodes], [f"node {n}" for n in nodes], "share of each class sent left", "RdBu"),
            (bottom, table.leaf_mix, [f"leaf {leaf}" for leaf in range(leaves)], "class mix arriving at each leaf",
             "Greens")):
        image = axes.imshow(values.numpy(), cmap=cmap, vmin=0.0, vmax=1.0, aspect="auto")
        axes.set_xticks(range(len(table.classes)), [str(c) for c in table.classes])
        axes.set_yticks(range(len(rows)), rows)
        axes.set_title(title)
        for (row, column), value in zip(((r, c) for r in range(len(rows)) for c in range(len(table.classes))),
                                        values.flatten().tolist()):
            dark = abs(value - 0.5) > 0.3 if cmap == "RdBu" else value > 0.6
            axes.text(column, row, f"{value:.2f}", ha="center", va="center", fontsize=7,
                      color="white" if dark else "black")
        figure.colorbar(image, ax=axes, shrink=0.8)
    bottom.set_xlabel("class")
    return figure
