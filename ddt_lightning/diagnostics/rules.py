"""A trained tree as readable linear rules (``tree.txt``) and as a JSON structure that rebuilds it (``tree.json``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from ddt_lightning.checks import require
from ddt_lightning.diagnostics.effective import EffectiveLeaf, EffectiveNode, EffectiveTree
from ddt_lightning.tree import SoftDecisionTree

TREE_JSON_FORMAT = "ddt_lightning.tree/1"


def child_name(tree: SoftDecisionTree, child: int) -> str:
    """``"node j"`` for an internal child id, ``"leaf l"`` for a leaf (children past the internal nodes)."""
    return f"node {child}" if child < tree.num_internal else f"leaf {child - tree.num_internal}"


def scaled_node_weights(
    tree: SoftDecisionTree, feature_mean: torch.Tensor, feature_std: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Node weights ``[num_internal, D]`` and biases ``[num_internal]`` over standardised ``z = (x - mean) / std``.

    ``w . x + b = (w * std) . z + (b + w . mean)``, so each weight is scaled by its feature's spread
    and the rule takes the same decision as the raw one.
    """
    weight, bias = tree.nodes.weight.detach().double(), tree.nodes.bias.detach().double()
    mean, std = feature_mean.double().flatten(), feature_std.double().flatten()
    return weight * std, bias + weight @ mean


def _format_term(coefficient: float, name: str, first: bool) -> str:
    magnitude = f"{abs(coefficient):.2f}·{name}"
    if first:
        return f"−{magnitude}" if coefficient < 0 else magnitude
    return f" {'−' if coefficient < 0 else '+'} {magnitude}"


def node_rule(
    weights: torch.Tensor, bias: float, feature_names: Sequence[str], max_terms: int = 8
) -> tuple[str, float]:
    """One node as ``"0.93·pole_angle − 0.05·cart_position + 0.01 > 0"`` plus its steepness (the weights' norm).

    Weights and bias are divided by the weights' L2 norm so rules of different nodes read on one
    scale; the sign of the expression (the decision) is unchanged.  Terms are sorted by size, and
    only the ``max_terms`` largest are written (image inputs have hundreds).
    """
    norm = float(weights.norm())
    scale = norm if norm > 0 else 1.0
    coefficients = (weights / scale).tolist()
    order = sorted(range(len(coefficients)), key=lambda f: -abs(coefficients[f]))
    shown = order[:max_terms]
    text = "".join(_format_term(coefficients[f], feature_names[f], i == 0) for i, f in enumerate(shown))
    if len(order) > len(shown):
        text += f" + ({len(order) - len(shown)} smaller terms)"
    offset = bias / scale
    text += f" {'−' if offset < 0 else '+'} {abs(offset):.2f} > 0"
    return text, norm


def rules_text(
    tree: SoftDecisionTree,
    feature_names: Sequence[str],
    feature_mean: torch.Tensor,
    feature_std: torch.Tensor,
    max_terms: int = 8,
    effective: EffectiveTree | None = None,
) -> str:
    """The tree as indented text: one linear rule per internal node, class distribution per leaf.

    With ``effective`` (:func:`~ddt_lightning.diagnostics.effective.effective_tree`), only its kept nodes and
    merged leaves are written, and the removed nodes are listed in the header.
    """
    require(len(feature_names) == tree.input_dim, "feature_names", f"{tree.input_dim} names", len(feature_names))
    weights, biases = scaled_node_weights(tree, feature_mean, feature_std)
    values = tree.class_values.tolist()
    distributions = tree.leaf_distributions().detach().tolist()
    rewards = tree.leaf_rewards().detach().tolist()
    lines = [
        f"# Reward tree: depth {tree.depth}, {tree.num_internal} internal nodes, {tree.num_leaves} leaves, "
        f"reward classes R = [{', '.join(f'{v:g}' for v in values)}], beta = {float(tree.beta):.3g}",
        "# Each feature is standardised over the training states, z = (x − mean) / std; coefficients are",
        "# divided by their norm ('steepness': larger means a sharper split).",
    ]
    if len(feature_names) <= 16:
        spreads = ", ".join(
            f"{name} mean {float(m):.3g} std {float(s):.3g}"
            for name, m, s in zip(feature_names, feature_mean.flatten(), feature_std.flatten())
        )
        lines.append(f"# {spreads}")

    def leaf_line(leaf: int) -> str:
        q = ", ".join(f"{p:.2f}" for p in distributions[leaf])
        return f"leaf {leaf}: Q = [{q}], expected reward {rewards[leaf]:.3f}"

    def node_line(node: int, left: str, right: str) -> str:
        rule, steepness = node_rule(weights[node], float(biases[node]), feature_names, max_terms)
        return (f"node {node}: if {rule} go left ({left}), else right ({right})   "
                f"[steepness {steepness * float(tree.beta):.3g}]")

    def visit(child: int, level: int) -> None:
        indent = "  " * level
        if child >= tree.num_internal:
            lines.append(indent + leaf_line(child - tree.num_internal))
            return
        lines.append(indent + node_line(child, child_name(tree, 2 * child + 1), child_name(tree, 2 * child + 2)))
        visit(2 * child + 1, level + 1)
        visit(2 * child + 2, level + 1)

    def name(part: EffectiveNode | EffectiveLeaf) -> str:
        if isinstance(part, EffectiveNode):
            return f"node {part.node}"
        return f"leaf {part.leaves[0]}" if len(part.leaves) == 1 else "leaves " + "+".join(map(str, part.leaves))

    def visit_effective(part: EffectiveNode | EffectiveLeaf, level: int) -> None:
        indent = "  " * level
        if isinstance(part, EffectiveNode):
            lines.append(indent + node_line(part.node, name(part.left), name(part.right)))
            visit_effective(part.left, level + 1)
            visit_effective(part.right, level + 1)
        elif len(part.leaves) == 1:
            lines.append(indent + leaf_line(part.leaves[0]))
        else:
            lines.append(f"{indent}{name(part)} (merged: each one's most probable reward is "
                         f"{values[part.hard_class]:g}): hard reward {values[part.hard_class]:g}")

    if effective is None:
        visit(0, 0)
    else:
        kept = len(effective.nodes())
        lines.append(f"# Effective tree: {kept} of {tree.num_internal} internal nodes kept and "
                     f"{len(effective.leaves())} leaves; a node sending >= {effective.threshold:.0%} of the training "
                     "states' path mass one way is replaced by that child, and leaves of one class merge.")
        removed = []
        for node, way in sorted(effective.forced.items()):
            share = float(effective.left_share[node]) if way else 1 - float(effective.left_share[node])
            removed.append(f"node {node} (sends {100 * share:.1f}% {'left' if way else 'right'})")
        if removed:
            lines.append("# Removed: " + ", ".join(removed) + ".  The full tree is in tree_full.txt.")
        visit_effective(effective.root, 0)
    return "\n".join(lines) + "\n"


def tree_to_dict(
    tree: SoftDecisionTree,
    feature_names: Sequence[str] = (),
    feature_mean: torch.Tensor | None = None,
    feature_std: torch.Tensor | None = None,
) -> dict[str, Any]:
    """The full structure as plain JSON types; :func:`tree_from_dict` rebuilds an identical tree from it."""
    weight, bias = tree.nodes.weight.detach(), tree.nodes.bias.detach()
    nodes = [
        {"id": i, "weight": weight[i].tolist(), "bias": float(bias[i]),
         "left": child_name(tree, 2 * i + 1), "right": child_name(tree, 2 * i + 2)}
        for i in range(tree.num_internal)
    ]
    distributions, rewards = tree.leaf_distributions().detach(), tree.leaf_rewards().detach()
    leaves = [
        {"id": l, "logits": tree.leaf_logits[l].detach().tolist(), "distribution": distributions[l].tolist(),
         "expected_reward": float(rewards[l])}
        for l in range(tree.num_leaves)
    ]
    return {
        "format": TREE_JSON_FORMAT,
        "input_dim": tree.input_dim,
        "depth": tree.depth,
        "class_values": tree.class_values.tolist(),
        "log_beta": float(tree.log_beta.detach()),
        "beta": float(tree.beta.detach()),
        "learn_beta": tree.learn_beta,
        "feature_names": list(feature_names),
        "feature_mean": None if feature_mean is None else feature_mean.flatten().tolist(),
        "feature_std": None if feature_std is None else feature_std.flatten().tolist(),
        "routing": "node i goes left with probability sigmoid(beta * (weight . x + bias)); "
                   "children of node i are 2i+1 (left) and 2i+2 (right), breadth-first",
        "nodes": nodes,
        "leaves": leaves,
    }


def tree_from_dict(data: dict[str, Any]) -> SoftDecisionTree:
    """Rebuild the tree written by :func:`tree_to_dict` (same parameters and buffers, bit for bit)."""
    require(data.get("format") == TREE_JSON_FORMAT, "tree.json format", repr(TREE_JSON_FORMAT), data.get("format"))
    tree = SoftDecisionTree(
        input_dim=int(data["input_dim"]), depth=int(data["depth"]), reward_values=data["class_values"],
        learn_beta=bool(data["learn_beta"]),
    )
    with torch.no_grad():
        tree.log_beta.copy_(torch.tensor(data["log_beta"]))
        tree.nodes.weight.copy_(torch.tensor([node["weight"] for node in data["nodes"]]))
        tree.nodes.bias.copy_(torch.tensor([node["bias"] for node in data["nodes"]]))
        tree.leaf_logits.copy_(torch.tensor([leaf["logits"] for leaf in data["leaves"]]))
    return tree


def save_tree_json(path: str | Path, tree: SoftDecisionTree, **context: Any) -> None:
    """Write :func:`tree_to_dict` (``context``: feature names and spreads) to ``path``."""
    Path(path).write_text(json.dumps(tree_to_dict(tree, **context), indent=1))


def load_tree_json(path: str | Path) -> SoftDecisionTree:
    """Read a ``tree.json`` back into a :class:`SoftDecisionTree`."""
    return tree_from_dict(json.loads(Path(path).read_text()))
