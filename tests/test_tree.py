"""Tree maths on tiny trees with hand-set weights."""

import math

import pytest
import torch

from ddt_lightning.tree import SoftDecisionTree, reward_class_values


def hand_set_depth2_tree() -> SoftDecisionTree:
    """Depth 2 over 2 features: root splits on x0, left child on x1, right child on -x1."""
    tree = SoftDecisionTree(input_dim=2, depth=2, num_classes=2, reward_range=(0.0, 1.0), beta=1.0)
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 2.0], [0.0, -1.0]]))
        tree.nodes.bias.copy_(torch.tensor([0.5, 0.0, 1.0]))
        # Leaf class logits; leaf l's distribution is softmax of its row.
        tree.leaf_logits.copy_(torch.tensor([[0.0, 0.0], [2.0, 0.0], [0.0, 3.0], [-1.0, 1.0]]))
    return tree


def sigmoid(z: float) -> float:
    return 1 / (1 + math.exp(-z))


def test_path_probabilities_sum_to_one():
    tree = SoftDecisionTree(input_dim=3, depth=4, num_classes=3)
    x = torch.randn(64, 3) * 5
    # Every state is routed somewhere: the leaf probabilities form a distribution.
    torch.testing.assert_close(tree.path_probs(x).sum(-1), torch.ones(64))


def test_soft_reward_matches_hand_computation():
    tree = hand_set_depth2_tree()
    x = [0.3, -0.7]
    p_root = sigmoid(1.0 * x[0] + 0.5)
    p_left = sigmoid(2.0 * x[1])
    p_right = sigmoid(-1.0 * x[1] + 1.0)
    paths = [p_root * p_left, p_root * (1 - p_left), (1 - p_root) * p_right, (1 - p_root) * (1 - p_right)]
    # Expected reward of a two-class leaf with values (0, 1) is the probability of class 1.
    leaf_logits = [[0.0, 0.0], [2.0, 0.0], [0.0, 3.0], [-1.0, 1.0]]
    leaf_values = [math.exp(b) / (math.exp(a) + math.exp(b)) for a, b in leaf_logits]
    expected = sum(p * v for p, v in zip(paths, leaf_values))
    got = tree(torch.tensor([x]))
    assert got.item() == pytest.approx(expected, abs=1e-6)
    torch.testing.assert_close(tree.path_probs(torch.tensor([x]))[0], torch.tensor(paths))


def test_hard_reward_uses_the_most_probable_leaf_and_class():
    tree = hand_set_depth2_tree()
    # x0 = 10 sends the root left; x1 = -10 sends node 1 right: leaf 1, whose most probable class is 0.
    # x0 = -10 goes right; x1 = -10 sends node 2 left: leaf 2, most probable class 1.
    x = torch.tensor([[10.0, -10.0], [-10.0, -10.0]])
    assert tree.path_probs(x).argmax(-1).tolist() == [1, 2]
    assert tree.hard_reward(x).tolist() == [0.0, 1.0]


def test_large_beta_gives_near_hard_routing():
    tree = hand_set_depth2_tree()
    torch.manual_seed(0)  # unseeded, some draws put a state within 7e-4 of a split, where beta = 1e4 is still soft
    x = torch.randn(200, 2)
    soft = SoftDecisionTree(input_dim=2, depth=2, beta=1e4)
    soft.load_state_dict({**tree.state_dict(), "log_beta": torch.tensor(math.log(1e4))})
    # With beta huge, each state's path mass sits on one leaf.
    assert soft.path_probs(x).max(-1).values.min() > 0.999
    assert tree.path_probs(x).max(-1).values.min() < 0.999


def test_log_space_routing_matches_the_plain_product_at_depth_10():
    torch.manual_seed(0)
    tree = SoftDecisionTree(input_dim=4, depth=10, beta=0.5).double()
    x = torch.randn(16, 4, dtype=torch.float64)
    left = tree.routing_probs(x)
    # Independent reference: walk each leaf's path and multiply the routing probabilities.
    expected = torch.ones(16, tree.num_leaves, dtype=torch.float64)
    for leaf in range(tree.num_leaves):
        node = leaf + tree.num_internal
        while node > 0:
            parent = (node - 1) // 2
            went_left = node == 2 * parent + 1
            expected[:, leaf] *= left[:, parent] if went_left else 1 - left[:, parent]
            node = parent
    torch.testing.assert_close(tree.path_probs(x), expected, rtol=1e-10, atol=1e-300)


def test_gradients_reach_every_parameter():
    tree = SoftDecisionTree(input_dim=3, depth=3, num_classes=4, learn_beta=True)
    tree(torch.randn(32, 3)).sum().backward()
    for name, parameter in tree.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


def test_batched_input_shapes():
    tree = SoftDecisionTree(input_dim=5, depth=2)
    x = torch.randn(4, 2, 7, 5)
    assert tree(x).shape == (4, 2, 7)
    torch.testing.assert_close(tree(x), tree(x.reshape(-1, 5)).reshape(4, 2, 7))


def test_reward_class_values():
    torch.testing.assert_close(reward_class_values(3, (0.0, 1.0)), torch.tensor([0.0, 0.5, 1.0]))
    torch.testing.assert_close(reward_class_values(2, (0, 1), [2.0, -1.0]), torch.tensor([2.0, -1.0]))


def test_learnable_beta_is_a_parameter_kept_positive_through_its_log():
    tree = SoftDecisionTree(input_dim=1, depth=1, beta=2.0, learn_beta=True)
    assert "log_beta" in dict(tree.named_parameters()) and tree.beta.item() == pytest.approx(2.0)
    # A step that drives log beta far below zero still leaves beta = exp(log beta) > 0.
    optimizer = torch.optim.SGD([tree.log_beta], lr=60.0)
    tree.log_beta.backward()  # its gradient is 1, so one step moves log(2) to log(2) - 60
    optimizer.step()
    assert tree.log_beta.item() == pytest.approx(math.log(2.0) - 60.0, rel=1e-6)
    assert tree.beta.item() == pytest.approx(2.0 * math.exp(-60.0), rel=1e-5) and tree.beta.item() > 0
    fixed = SoftDecisionTree(input_dim=1, depth=1, beta=2.0)
    assert "log_beta" not in dict(fixed.named_parameters()) and not fixed.learn_beta


def test_balance_penalty_matches_hand_computation():
    tree = SoftDecisionTree(input_dim=1, depth=1)
    with torch.no_grad():
        tree.nodes.weight.fill_(1.0)
        tree.nodes.bias.fill_(0.0)
    x = torch.tensor([[0.0], [2.0]])
    alpha = (sigmoid(0.0) + sigmoid(2.0)) / 2  # root reach is 1 for every state
    expected = -(1.0 * 0.5 * (math.log(alpha) + math.log(1 - alpha)))
    assert tree.balance_penalty(x).item() == pytest.approx(expected, rel=1e-6)


def test_node_depths_are_the_levels_also_past_depth_21():
    # floor(log2(i + 1)) in float32 puts nodes 2^k - 2 (breadth first) one level down from depth 22 on.
    tree = SoftDecisionTree(input_dim=1, depth=22, num_classes=2)
    levels = torch.tensor([math.floor(math.log2(i + 1)) for i in range(tree.num_internal)], dtype=torch.float32)
    assert torch.equal(tree.node_depth, levels)


def test_balance_penalty_of_a_node_the_batch_barely_reaches_is_its_even_split():
    # The root sends every state left with probability sigmoid(30): node 2 gets a batch mass of 4e-13 and, with zero
    # weights, splits it evenly (a_2 = 0.5), as node 1 does; a_0 = sigmoid(30) is clamped to 1 - 1e-6.
    tree = SoftDecisionTree(input_dim=1, depth=2)
    with torch.no_grad():
        tree.nodes.weight.fill_(0.0)
        tree.nodes.bias.copy_(torch.tensor([30.0, 0.0, 0.0]))
    alpha_root = float(torch.tensor(1 - 1e-6))  # the clamp, in float32
    expected = -0.5 * (math.log(alpha_root) + math.log(1 - alpha_root)) - 2 * 0.5 * 0.5 * 2 * math.log(0.5)
    assert tree.balance_penalty(torch.ones(4, 1)).item() == pytest.approx(expected, rel=1e-5)


def test_balance_penalty_weights_each_node_by_its_reach_and_depth():
    # Depth 2, every node routes left with sigmoid(x); states x = 0 and x = 2 (s = sigmoid(2)).
    tree = SoftDecisionTree(input_dim=1, depth=2)
    with torch.no_grad():
        tree.nodes.weight.fill_(1.0)
        tree.nodes.bias.fill_(0.0)
    s = sigmoid(2.0)
    a_root = (0.5 + s) / 2
    a_left = (0.5 * 0.5 + s * s) / (0.5 + s)  # reach of node 1: the root's left probability
    a_right = (0.5 * 0.5 + (1 - s) * s) / (0.5 + (1 - s))  # reach of node 2: the root's right probability
    f = lambda a: math.log(a) + math.log(1 - a)  # noqa: E731
    expected = -(1.0 * 0.5 * f(a_root) + 0.5 * 0.5 * f(a_left) + 0.5 * 0.5 * f(a_right))
    assert (a_root, a_left, a_right) == pytest.approx((0.690399, 0.742906, 0.573307), abs=1e-6)
    assert tree.balance_penalty(torch.tensor([[0.0], [2.0]])).item() == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"depth": 0}, "depth must be an integer >= 1 but got 0."),
        ({"num_classes": 1}, "num_classes must be an integer >= 2 but got 1."),
        ({"reward_range": (1.0, 1.0)}, r"reward_range must be \[r_min, r_max\] with r_min < r_max but got \[1.0, 1.0\]."),
        ({"beta": 0.0}, "beta must be a finite number > 0 but got 0.0."),
        ({"beta": -1.0}, "beta must be a finite number > 0 but got -1.0."),
        ({"reward_values": [0.0, float("inf")]}, r"reward_values must be finite numbers but got \[0.0, inf\]."),
    ],
)
def test_bad_tree_settings_fail_with_one_clear_message(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        SoftDecisionTree(input_dim=2, **kwargs)


@pytest.mark.parametrize("features", [1, 3])
def test_states_of_another_width_fail_in_one_line(features):
    with pytest.raises(ValueError, match=rf"^x\.shape\[-1\] must be input_dim=2 but got \(5, {features}\)\.$"):
        SoftDecisionTree(input_dim=2)(torch.zeros(5, features))


@pytest.mark.parametrize(("input_dim", "depth"), [(2, 4), (20, 2)])  # more nodes than inputs, and fewer
def test_node_logit_gradients_match_nn_linear(input_dim, depth):
    # node_logits takes the weight gradient in whichever orientation BLAS runs faster; the values must be
    # nn.Linear's, for the input, the weight and the bias alike.
    torch.manual_seed(0)
    tree = SoftDecisionTree(input_dim, depth, beta=1.7).double()
    states = torch.randn(3, 5, input_dim, dtype=torch.float64, requires_grad=True)
    upstream = torch.randn(3, 5, tree.num_internal, dtype=torch.float64)
    inputs = (states, tree.nodes.weight, tree.nodes.bias)
    ours = torch.autograd.grad(tree.node_logits(states), inputs, upstream)
    linear = torch.autograd.grad(tree.beta * torch.nn.functional.linear(states, tree.nodes.weight, tree.nodes.bias),
                                 inputs, upstream)
    for got, expected in zip(ours, linear):
        torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("input_dim", "depth", "num_classes"), [(2, 10, 2), (784, 4, 10)])
def test_construction_bytes_cover_what_the_tree_holds(input_dim, depth, num_classes):
    tree = SoftDecisionTree(input_dim, depth, num_classes)
    held = sum(t.numel() * t.element_size() for t in (*tree.parameters(), *tree.buffers()))
    # The estimate the memory check uses: what the tree keeps, plus the temporaries that initialise it.
    assert held <= SoftDecisionTree.construction_bytes(input_dim, depth, num_classes) <= 2 * held
