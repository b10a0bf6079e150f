"""The effective tree of hand-set trees: saturated splits removed, leaves of one class merged, fidelity measured,
and how tree.txt and the alignment report say it."""

from __future__ import annotations

import warnings

import pytest
import torch

from ddt_lightning.diagnostics.effective import (
    EffectiveLeaf, EffectiveNode, effective_hard_reward, effective_sentence, effective_soft_reward,
    effective_summary, effective_to_dict, effective_tree,
)
from ddt_lightning.diagnostics.rules import rules_text
from ddt_lightning.tree import SoftDecisionTree


def hand_set(weights, biases, leaf_classes, beta=1.0) -> SoftDecisionTree:
    """A depth-2 tree over one feature with the given node weights, biases and each leaf's most probable class."""
    tree = SoftDecisionTree(1, depth=2, beta=beta)
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.tensor(weights, dtype=torch.float32)[:, None])
        tree.nodes.bias.copy_(torch.tensor(biases, dtype=torch.float32))
        tree.leaf_logits.copy_(torch.nn.functional.one_hot(torch.tensor(leaf_classes), 2).float() * 4)
    return tree


STATES = torch.linspace(-3, 3, 601)[:, None]


def test_saturated_splits_are_removed_and_the_effective_tree_agrees_with_the_full_one():
    # Root splits at x = 0; node 1 (reached by x > 0) always goes left; node 2 (reached by x < 0) splits at x = 1,
    # so every state reaching it goes right. Leaves' classes: 1, 0, 1, 0.
    tree = hand_set([1.0, 0.0, 1.0], [0.0, 20.0, -1.0], [1, 0, 1, 0], beta=10.0)
    effective = effective_tree(tree, STATES)
    assert effective.forced == {1: True, 2: False}
    assert effective.removed(3) == {1: "all left", 2: "all right"}
    assert effective.root == EffectiveNode(0, EffectiveLeaf((0,), 1), EffectiveLeaf((3,), 0))
    summary = effective_summary(tree, effective, STATES)
    assert (summary["effective_internal_nodes"], summary["effective_leaves"]) == (1, 2)
    assert summary["hard_agreement"] == 1.0 and summary["soft_pearson"] > 0.9999
    # The hard reward is 1 right of 0 and 0 left of it.
    assert torch.equal(effective_hard_reward(tree, effective, STATES), (STATES[:, 0] >= 0).float())
    assert effective_sentence(summary) == "depth 2 (3 nodes) reads as 1 nodes, with 100.0% agreement"


def test_two_leaves_of_one_class_merge_and_keep_their_soft_mixture():
    # No split is saturated on states spread around 0; leaves 2 and 3 share class 1.
    tree = hand_set([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0, 1, 1, 1])
    effective = effective_tree(tree, STATES)
    assert effective.forced == {}
    assert effective.removed(3) == {2: "its leaves merge"}
    assert effective.root == EffectiveNode(0, EffectiveNode(1, EffectiveLeaf((0,), 0), EffectiveLeaf((1,), 1)),
                                           EffectiveLeaf((2, 3), 1))
    # Nothing was removed, so the soft reward is the full tree's, exactly.
    torch.testing.assert_close(effective_soft_reward(tree, effective, STATES), tree(STATES).detach())
    assert effective_to_dict(tree, effective)["root"]["right"] == {"leaves": [2, 3], "hard_class": 1,
                                                                    "hard_reward": 1.0}
    text = rules_text(tree, ["x"], torch.zeros(1), torch.ones(1), effective=effective)
    assert "node 0: if" in text and "go left (node 1), else right (leaves 2+3)" in text
    assert "leaves 2+3 (merged: each one's most probable reward is 1): hard reward 1" in text
    assert "# Effective tree: 2 of 3 internal nodes kept and 3 leaves" in text


def test_a_node_below_the_side_a_removed_node_never_takes_is_cut_off():
    # The root sends every state left (x + 20 > 0 on [-3, 3]), so node 2 is never reached; node 1 splits at 0.
    tree = hand_set([1.0, 1.0, 1.0], [20.0, 0.0, 0.0], [0, 1, 0, 1], beta=10.0)
    effective = effective_tree(tree, STATES)
    assert effective.root == EffectiveNode(1, EffectiveLeaf((0,), 0), EffectiveLeaf((1,), 1))
    assert effective.removed(3) == {0: "all left", 2: "cut off by node 0"}


def test_at_depth_three_every_node_below_a_removed_side_is_cut_off_by_the_removed_node():
    # Node 0 sends every state left (x + 20 > 0); node 1 splits at 0, node 3 (reached by x > 0) at 1 and node 4
    # (reached by x < 0) at -1. Leaves 0 and 1 differ in class; leaves 2 and 3 share one, so node 4 merges.
    tree = SoftDecisionTree(1, depth=3, beta=10.0)
    with torch.no_grad():
        tree.nodes.weight.fill_(1.0)
        tree.nodes.bias.copy_(torch.tensor([20.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0]))
        tree.leaf_logits.copy_(torch.nn.functional.one_hot(torch.tensor([0, 1, 1, 1, 0, 1, 0, 1]), 2).float() * 4)
    effective = effective_tree(tree, STATES)
    assert effective.root == EffectiveNode(1, EffectiveNode(3, EffectiveLeaf((0,), 0), EffectiveLeaf((1,), 1)),
                                           EffectiveLeaf((2, 3), 1))
    assert effective.removed(7) == {0: "all left", 2: "cut off by node 0", 4: "its leaves merge",
                                    5: "cut off by node 0", 6: "cut off by node 0"}


def test_the_left_share_weighs_each_state_by_the_path_mass_reaching_the_node():
    # Node 1 is reached with probability sigmoid(x) and sends left with probability sigmoid(x).
    tree = hand_set([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0, 1, 0, 1])
    effective = effective_tree(tree, STATES)
    reach = torch.sigmoid(STATES[:, 0])
    torch.testing.assert_close(effective.left_share[1], (reach * reach).sum() / reach.sum())
    torch.testing.assert_close(effective.mass[0], torch.tensor(601.0))


def test_a_node_reached_with_a_tiny_mass_keeps_its_share():
    from ddt_lightning.diagnostics.effective import node_path_mass
    from ddt_lightning.diagnostics.routing_table import routing_table

    # The root sends every state left with probability sigmoid(80): node 2 (right) is reached with mass ~4 * 1.8e-35
    # and, with zero weights, splits it evenly.
    tree = SoftDecisionTree(1, depth=2)
    with torch.no_grad():
        tree.nodes.weight.fill_(0.0)
        tree.nodes.bias.copy_(torch.tensor([80.0, 0.0, 0.0]))
    states = torch.ones(4, 1)
    mass, share = node_path_mass(tree, states)
    assert 0 < mass[2].item() < 1e-33 and share.tolist() == pytest.approx([1.0, 0.5, 0.5])
    table = routing_table(tree, states, torch.zeros(4, dtype=torch.long))
    assert table.left_share[:, 0].tolist() == pytest.approx([1.0, 0.5, 0.5])


def test_the_routing_table_of_a_depth_one_tree_over_two_classes_is_the_hand_computed_shares():
    from ddt_lightning.diagnostics.routing_table import RoutingTable, plot_routing_table, routing_table

    tree = SoftDecisionTree(1, depth=1)
    with torch.no_grad():
        tree.nodes.weight.fill_(1.0)
        tree.nodes.bias.fill_(0.0)
    # Class 0 at x = -2 (three states), class 1 at x = 1 (two states); the root sends x left with sigmoid(x).
    states = torch.tensor([[-2.0], [-2.0], [-2.0], [1.0], [1.0]])
    table = routing_table(tree, states, torch.tensor([0, 0, 0, 1, 1]))
    low, high = torch.sigmoid(torch.tensor(-2.0)), torch.sigmoid(torch.tensor(1.0))
    torch.testing.assert_close(table.left_share[0], torch.stack((low, high)))
    torch.testing.assert_close(table.mass[0], torch.tensor([3.0, 2.0]))
    left = torch.stack((3 * low, 2 * high))
    right = torch.stack((3 * (1 - low), 2 * (1 - high)))
    torch.testing.assert_close(table.leaf_mix, torch.stack((left / left.sum(), right / right.sum())))
    assert table.sent_left(0) == [1]
    # A class split evenly counts as sent left: "at least" the share, as sent_left says.
    even = RoutingTable([0, 1, 2], torch.tensor([[0.5, 0.49, 0.9]], dtype=torch.float64), torch.ones(1, 3),
                        torch.ones(2, 3))
    assert even.sent_left(0) == [0, 2] and even.sent_left(0, at_least=0.9) == [2]
    figure = plot_routing_table(table)
    assert [axes.get_title() for axes in figure.axes[:2]] == ["share of each class sent left",
                                                             "class mix arriving at each leaf"]


def test_the_effective_tree_figure_draws_the_kept_nodes_and_the_merged_leaves(tmp_path):
    from ddt_lightning.diagnostics.tree_diagram import plot_effective_tree

    tree = hand_set([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0, 1, 1, 1])
    effective = effective_tree(tree, STATES)
    figure = plot_effective_tree(tree, effective, torch.rand(3, 4, 4))
    figure.savefig(tmp_path / "tree.png")
    titles = [axes.get_title() for axes in figure.axes if axes.get_title()]
    assert titles == ["node 0", "node 1", "leaf 0\nhard r = 0", "leaf 1\nhard r = 1", "leaves 2+3\nhard r = 1"]
    assert figure.get_suptitle() == "Effective reward tree: 2 of 3 nodes, 3 leaves (the full tree: tree_full.png)"


def test_the_effective_tree_figure_keeps_its_layout_with_a_colour_bar_and_axis_labels(tmp_path):
    from ddt_lightning.diagnostics.tree_diagram import plot_effective_tree

    tree = hand_set([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0, 1, 0, 1])  # nothing merges: four leaf panels in a row
    figure = plot_effective_tree(tree, effective_tree(tree, STATES), torch.rand(3, 4, 4), extent=(-6, 6, -15, 13),
                                 axis_labels=("cart_position", "pole_angle"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        figure.savefig(tmp_path / "tree.png")
    # A colour bar taking its room from the root's panel made constrained layout give up (it warns, and the leaf
    # panels then overlap).
    assert [str(warning.message) for warning in caught] == []


def test_a_tree_that_reads_as_one_leaf_gives_exactly_that_leafs_soft_reward():
    # The root and node 1 send every state left; node 2 still splits, on states that never reach it.
    tree = hand_set([1.0, 0.0, 1.0], [5.0, 20.0, 0.0], [1, 0, 1, 0], beta=10.0)
    effective = effective_tree(tree, STATES)
    assert effective.forced == {0: True, 1: True} and effective.root == EffectiveLeaf((0,), 1)
    soft = effective_soft_reward(tree, effective, STATES)
    assert torch.equal(soft, torch.full_like(soft, float(tree.leaf_rewards()[0].detach())))
    summary = effective_summary(tree, effective, STATES)
    # A constant has no correlation to report; the mix of the full tree's values left noise of ~1e-7 here.
    assert summary["hard_agreement"] == 1.0 and summary["soft_pearson"] is None


def test_the_summary_json_and_text_of_an_effective_tree_name_its_removed_directions_and_kept_sizes():
    saturated = hand_set([1.0, 0.0, 1.0], [0.0, 20.0, -1.0], [1, 0, 1, 0], beta=10.0)
    effective = effective_tree(saturated, STATES)
    assert effective_to_dict(saturated, effective)["removed_nodes"] == {"1": "left", "2": "right"}
    text = rules_text(saturated, ["x"], torch.zeros(1), torch.ones(1), effective=effective)
    assert "node 1 (sends 100.0% left), node 2 (sends 100.0% right)" in text
    # At threshold 1 only a node that sends every state's mass one way goes: node 1 (sigmoid(200) is 1 in float32),
    # not node 2 (sigmoid(-10) leaves 0.005% on its left).
    assert effective_tree(saturated, STATES, threshold=1.0).forced == {1: True}
    # Merged leaves 2+3 count as one leaf and their node as removed: 2 of 3 nodes, 3 leaves.
    merging = hand_set([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0, 1, 1, 1])
    merged = effective_tree(merging, STATES)
    summary = effective_summary(merging, merged, STATES)
    assert (summary["effective_internal_nodes"], summary["effective_leaves"]) == (2, 3)
    # Node 1's left share is its left probability weighted by the mass reaching it (the root's left probability).
    reach = torch.sigmoid(STATES[:, 0])
    expected = float((reach * reach).sum() / reach.sum())
    assert effective_to_dict(merging, merged)["root"]["left"]["left_share"] == pytest.approx(expected, abs=1e-6)


def test_merged_leaves_score_as_their_most_probable_member():
    # Root at 0, node 1 (x > 0) at 0, node 2 (x < 0) at 0 with weight 2; leaves 2 and 3 share class 1 and merge.
    # Left of 0 the merged leaf wins through its more probable member, as the full tree's hard reward says.
    tree = hand_set([1.0, 1.0, 2.0], [0.0, 0.0, 0.0], [1, 0, 1, 1])
    effective = effective_tree(tree, STATES)
    assert effective.root == EffectiveNode(0, EffectiveNode(1, EffectiveLeaf((0,), 1), EffectiveLeaf((1,), 0)),
                                           EffectiveLeaf((2, 3), 1))
    hard = effective_hard_reward(tree, effective, STATES)
    assert hard[0] == 1.0 and torch.equal(hard, tree.hard_reward(STATES))
