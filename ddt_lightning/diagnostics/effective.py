"""The effective tree: what a trained tree does on a set of states, with the splits it does not make taken out.

- A node that sends at least ``threshold`` (default 99%) of the states' path mass one way is replaced by that child.
- A subtree whose leaves all have the same most probable class is merged into one leaf with that (hard) output.

Both readings route each removed node all the way it sends the states. The hard reward is the class of the most
probable leaf, as the full tree's is; the soft reward is the full tree's mixture (merged leaves keep theirs).
Counts and accuracies are taken from the hard output.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from ddt_lightning.checks import require
from ddt_lightning.metrics import finite_or_none, pearson
from ddt_lightning.tree import SoftDecisionTree, leaf_log_probs

DEFAULT_THRESHOLD = 0.99
_FORCED_LOGIT = 1e6


@dataclass(frozen=True)
class EffectiveLeaf:
    """A leaf of the effective tree: the full tree's leaves merged into it, and their common most probable class."""

    leaves: tuple[int, ...]
    hard_class: int


@dataclass(frozen=True)
class EffectiveNode:
    """A node of the full tree that the effective tree keeps, with its effective children."""

    node: int
    left: EffectiveNode | EffectiveLeaf
    right: EffectiveNode | EffectiveLeaf


@dataclass(frozen=True)
class EffectiveTree:
    """The simplified structure of a tree on some states.

    Attributes:
        root: the effective root (a leaf when no split is made).
        threshold: the path-mass share above which a node counts as sending every state one way.
        forced: each removed node's way (``True`` left), for the nodes on the states' paths.
        left_share: each internal node's share of the path mass it sends left ``[num_internal]``.
        mass: each internal node's path mass ``[num_internal]`` (summed over the states).
    """

    root: EffectiveNode | EffectiveLeaf
    threshold: float
    forced: dict[int, bool]
    left_share: torch.Tensor
    mass: torch.Tensor

    def nodes(self) -> list[EffectiveNode]:
        """The kept internal nodes, depth first."""
        found: list[EffectiveNode] = []

        def visit(part: EffectiveNode | EffectiveLeaf) -> None:
            if isinstance(part, EffectiveNode):
                found.append(part)
                visit(part.left)
                visit(part.right)

        visit(self.root)
        return found

    def removed(self, num_internal: int) -> dict[int, str]:
        """Why each of the full tree's ``num_internal`` nodes that the effective tree does not keep is gone.

        ``all left`` or ``all right``: it sends every state one way; ``cut off by node k``: a removed ancestor sends
        every state the other way; ``its leaves merge``: the leaves under it share one most probable class.
        """
        kept = {part.node for part in self.nodes()}
        reasons: dict[int, str] = {}
        for node in (node for node in range(num_internal) if node not in kept):
            if node in self.forced:
                reasons[node] = f"all {'left' if self.forced[node] else 'right'}"
                continue
            reasons[node] = "its leaves merge"
            child = node
            while child > 0:
                parent = (child - 1) // 2
                if parent in self.forced and self.forced[parent] != (child == 2 * parent + 1):
                    reasons[node] = f"cut off by node {parent}"
                    break
                child = parent
        return reasons

    def leaves(self) -> list[EffectiveLeaf]:
        """The effective leaves, left to right."""
        found: list[EffectiveLeaf] = []

        def visit(part: EffectiveNode | EffectiveLeaf) -> None:
            if isinstance(part, EffectiveLeaf):
                found.append(part)
            else:
                visit(part.left)
                visit(part.right)

        visit(self.root)
        return found


@torch.no_grad()
def node_path_mass(tree: SoftDecisionTree, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each internal node's path mass (summed probability of reaching it) and the share of it sent left."""
    flat = states.reshape(-1, tree.input_dim)
    reach = tree.node_reach(tree.path_probs(flat))  # [N, I]
    left = tree.routing_probs(flat)
    mass = reach.sum(0)
    # A node reached with a tiny mass (saturated routing upstream) still has its share: only 0 mass has none (0).
    share = torch.where(mass > 0, (reach * left).sum(0) / mass, 0.0)
    return mass, share


@torch.no_grad()
def effective_tree(tree: SoftDecisionTree, states: torch.Tensor, threshold: float = DEFAULT_THRESHOLD
                   ) -> EffectiveTree:
    """The effective tree of ``tree`` on ``states [N, D]`` (see the module's docstring)."""
    require(0.5 < threshold <= 1.0, "threshold", "a share in (0.5, 1]", threshold)
    mass, share = node_path_mass(tree, states)
    leaf_class = tree.leaf_logits.argmax(-1).tolist()
    forced: dict[int, bool] = {}

    def build(child: int) -> EffectiveNode | EffectiveLeaf:
        if child >= tree.num_internal:
            leaf = child - tree.num_internal
            return EffectiveLeaf((leaf,), leaf_class[leaf])
        # A node no state reaches sends nothing either way: it goes as its left share says, left when 0/0.
        left_share = float(share[child]) if float(mass[child]) > 0 else 1.0
        if left_share >= threshold or left_share <= 1 - threshold:
            forced[child] = left_share >= threshold
            return build(2 * child + 1 if forced[child] else 2 * child + 2)
        left, right = build(2 * child + 1), build(2 * child + 2)
        if isinstance(left, EffectiveLeaf) and isinstance(right, EffectiveLeaf) and left.hard_class == right.hard_class:
            return EffectiveLeaf(left.leaves + right.leaves, left.hard_class)
        return EffectiveNode(child, left, right)

    return EffectiveTree(build(0), threshold, forced, share, mass)


def _forced_leaf_log_probs(tree: SoftDecisionTree, effective: EffectiveTree, flat: torch.Tensor) -> torch.Tensor:
    """Log-probability of each leaf ``[N, L]`` with each removed node routing all the way it sends the states."""
    logits = tree.node_logits(flat)
    for node, goes_left in effective.forced.items():
        # A large finite logit: log-sigmoid gives exactly 0 one way and a huge negative number the other, never NaN.
        logits[:, node] = _FORCED_LOGIT if goes_left else -_FORCED_LOGIT
    return leaf_log_probs(logits, tree.level_sizes)


@torch.no_grad()
def effective_hard_reward(tree: SoftDecisionTree, effective: EffectiveTree, states: torch.Tensor) -> torch.Tensor:
    """The effective tree's hard reward: the class of its most probable leaf, as the full tree's hard reward is.

    Path probabilities are the full tree's with each removed node routing all one way; a merged leaf scores as its
    most probable member, so that without removed nodes this is exactly the full tree's hard reward.
    """
    path = _forced_leaf_log_probs(tree, effective, states.reshape(-1, tree.input_dim))  # [N, L]
    leaves = effective.leaves()
    scores = torch.stack([path[:, list(leaf.leaves)].max(1).values for leaf in leaves], dim=1)
    classes = torch.tensor([leaf.hard_class for leaf in leaves], device=scores.device)[scores.argmax(1)]
    return tree.class_values[classes].reshape(states.shape[:-1])


@torch.no_grad()
def effective_soft_reward(tree: SoftDecisionTree, effective: EffectiveTree, states: torch.Tensor) -> torch.Tensor:
    """The full tree's soft reward with every removed node routing all the way it sends the states."""
    # Leaf by leaf, as path probabilities: a leaf behind a removed node gets exactly 0, so a tree that reads as one
    # leaf gives exactly that leaf's reward (the tree's bottom-up mix left rounding noise of ~1e-7 there, and its
    # Pearson with the full tree was a number made of that noise).
    path = _forced_leaf_log_probs(tree, effective, states.reshape(-1, tree.input_dim)).exp()
    return (path @ tree.leaf_rewards()).reshape(states.shape[:-1])


def effective_summary(tree: SoftDecisionTree, effective: EffectiveTree, states: torch.Tensor) -> dict[str, Any]:
    """Effective sizes and fidelity to the full tree on ``states``: hard agreement and soft Pearson."""
    flat = states.reshape(-1, tree.input_dim)
    full_hard, full_soft = tree.hard_reward(flat), tree(flat)
    hard = effective_hard_reward(tree, effective, flat)
    soft = effective_soft_reward(tree, effective, flat)
    return {"threshold": effective.threshold, "depth": tree.depth, "internal_nodes": tree.num_internal,
            "leaves": tree.num_leaves, "effective_internal_nodes": len(effective.nodes()),
            "effective_leaves": len(effective.leaves()),
            "hard_agreement": float((hard == full_hard).double().mean()),
            # None when undefined (an effective tree of one leaf is constant): JSON has no NaN.
            "soft_pearson": finite_or_none(pearson(soft.detach(), full_soft.detach()))}


def effective_sentence(summary: dict[str, Any]) -> str:
    """``"depth 4 (15 nodes) reads as 6 nodes, with 99.7% agreement"``."""
    return (f"depth {summary['depth']} ({summary['internal_nodes']} nodes) reads as "
            f"{summary['effective_internal_nodes']} nodes, with {100 * summary['hard_agreement']:.1f}% agreement")


def effective_to_dict(tree: SoftDecisionTree, effective: EffectiveTree) -> dict[str, Any]:
    """The effective tree as plain JSON types (``tree_effective.json``): kept nodes and merged leaves."""
    values = tree.class_values.tolist()

    def part(item: EffectiveNode | EffectiveLeaf) -> dict[str, Any]:
        if isinstance(item, EffectiveLeaf):
            return {"leaves": list(item.leaves), "hard_class": item.hard_class,
                    "hard_reward": values[item.hard_class]}
        return {"node": item.node, "left_share": float(effective.left_share[item.node]),
                "left": part(item.left), "right": part(item.right)}

    return {"format": "ddt_lightning.effective_tree/1", "threshold": effective.threshold,
            "removed_nodes": {str(node): "left" if goes_left else "right"
                              for node, goes_left in sorted(effective.forced.items())},
            "root": part(effective.root)}
