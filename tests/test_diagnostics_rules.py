"""Rules text and tree.json round trip."""

import math

import torch

from ddt_lightning.diagnostics.rules import load_tree_json, rules_text, save_tree_json, tree_from_dict, tree_to_dict
from ddt_lightning.tree import SoftDecisionTree


def hand_set_tree() -> SoftDecisionTree:
    tree = SoftDecisionTree(2, depth=1, reward_values=[0.0, 1.0])
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.tensor([[0.5, -2.0]]))
        tree.nodes.bias.copy_(torch.tensor([0.1]))
        tree.leaf_logits.copy_(torch.tensor([[0.0, math.log(3.0)], [math.log(3.0), 0.0]]))
    return tree


def test_rules_text_of_a_hand_set_tree():
    # Scaled weights: (0.5 * 1, -2 * 0.5) = (0.5, -1); bias 0.1 + 0.5 * 1 = 0.6; norm sqrt(1.25) = 1.118.
    text = rules_text(hand_set_tree(), ("cart_position", "pole_angle"), torch.tensor([1.0, 0.0]),
                      torch.tensor([1.0, 0.5]))
    assert text == (
        "# Reward tree: depth 1, 1 internal nodes, 2 leaves, reward classes R = [0, 1], beta = 1\n"
        "# Each feature is standardised over the training states, z = (x − mean) / std; coefficients are\n"
        "# divided by their norm ('steepness': larger means a sharper split).\n"
        "# cart_position mean 1 std 1, pole_angle mean 0 std 0.5\n"
        "node 0: if −0.89·pole_angle + 0.45·cart_position + 0.54 > 0 go left (leaf 0), else right (leaf 1)"
        "   [steepness 1.12]\n"
        "  leaf 0: Q = [0.25, 0.75], expected reward 0.750\n"
        "  leaf 1: Q = [0.75, 0.25], expected reward 0.250\n"
    )


def test_rules_text_takes_the_same_decision_as_the_tree():
    torch.manual_seed(0)
    tree = SoftDecisionTree(3, depth=2)
    mean, std = torch.tensor([1.0, -2.0, 0.5]), torch.tensor([2.0, 0.1, 3.0])
    x = mean + std * torch.randn(200, 3)
    from ddt_lightning.diagnostics.rules import scaled_node_weights

    weights, biases = scaled_node_weights(tree, mean, std)
    z = (x.double() - mean.double()) / std.double()
    assert torch.equal(z @ weights.T + biases > 0, tree.routing_probs(x) > 0.5)


def test_rules_text_of_a_deep_tree_names_the_children_and_truncates_terms():
    tree = SoftDecisionTree(20, depth=2)
    text = rules_text(tree, [f"x{i}" for i in range(20)], torch.zeros(20), torch.ones(20), max_terms=3)
    lines = text.splitlines()[3:]  # three header lines (no spread line for more than 16 features)
    assert lines[0].startswith("node 0: if ") and "go left (node 1), else right (node 2)" in lines[0]
    assert "(17 smaller terms)" in lines[0]
    assert lines[1].startswith("  node 1: ") and "go left (leaf 0), else right (leaf 1)" in lines[1]
    assert lines[2].startswith("    leaf 0: Q = [")
    assert sum(line.strip().startswith("leaf") for line in lines) == 4


def test_tree_json_round_trips(tmp_path):
    torch.manual_seed(1)
    tree = SoftDecisionTree(5, depth=3, num_classes=4, reward_range=(-1.0, 2.0), beta=2.5, learn_beta=True)
    with torch.no_grad():
        tree.leaf_logits.normal_()
    save_tree_json(tmp_path / "tree.json", tree, feature_names=list("abcde"))
    rebuilt = load_tree_json(tmp_path / "tree.json")
    assert rebuilt.learn_beta and rebuilt.depth == 3
    original, copy = tree.state_dict(), rebuilt.state_dict()
    assert original.keys() == copy.keys()
    for key in original:
        assert torch.equal(original[key], copy[key]), key
    x = torch.randn(50, 5)
    assert torch.equal(tree(x), rebuilt(x))
    assert torch.equal(tree.hard_reward(x), rebuilt.hard_reward(x))


def test_tree_json_records_the_structure():
    data = tree_to_dict(hand_set_tree(), ("a", "b"))
    assert data["nodes"] == [{"id": 0, "weight": [0.5, -2.0], "bias": data["nodes"][0]["bias"], "left": "leaf 0",
                              "right": "leaf 1"}]
    assert abs(data["nodes"][0]["bias"] - 0.1) < 1e-7
    assert [round(leaf["expected_reward"], 6) for leaf in data["leaves"]] == [0.75, 0.25]
    assert tree_from_dict(data).class_values.tolist() == [0.0, 1.0]


def test_tree_json_of_another_format_is_refused():
    import pytest

    with pytest.raises(ValueError, match=r"tree.json format must be 'ddt_lightning.tree/1' but got 'other'\."):
        tree_from_dict({"format": "other"})
