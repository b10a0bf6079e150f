"""Property-based checks of the tree on random inputs, including extreme magnitudes and beta up to 1e4."""

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ddt_lightning.tree import SoftDecisionTree

finite_floats = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32)


@st.composite
def trees_and_states(draw):
    depth = draw(st.integers(1, 6))
    input_dim = draw(st.integers(1, 4))
    num_classes = draw(st.integers(2, 5))
    r_min = draw(st.floats(-100, 100, allow_nan=False))
    r_max = r_min + draw(st.floats(0.01, 100, allow_nan=False))
    beta = draw(st.floats(1e-3, 1e4))
    torch.manual_seed(draw(st.integers(0, 2**16)))
    tree = SoftDecisionTree(input_dim, depth, num_classes, (r_min, r_max), beta=beta)
    weight_scale = draw(st.sampled_from([1e-3, 1.0, 1e3]))
    with torch.no_grad():
        tree.nodes.weight.mul_(weight_scale)
        tree.leaf_logits.normal_(0, draw(st.sampled_from([0.1, 10.0, 100.0])))
    rows = draw(st.integers(1, 8))
    states = torch.tensor(draw(st.lists(st.lists(finite_floats, min_size=input_dim, max_size=input_dim),
                                        min_size=rows, max_size=rows)))
    return tree, states


@settings(max_examples=100, deadline=None)
@given(trees_and_states())
def test_routing_and_path_probabilities_are_finite_and_sum_to_one(case):
    tree, states = case
    routing = tree.routing_probs(states)
    paths = tree.path_probs(states)
    assert bool(torch.isfinite(routing).all()) and bool(((routing >= 0) & (routing <= 1)).all())
    assert bool(torch.isfinite(paths).all())
    torch.testing.assert_close(paths.sum(-1), torch.ones(states.shape[0]), atol=1e-5, rtol=0)


@settings(max_examples=100, deadline=None)
@given(trees_and_states())
def test_soft_reward_stays_within_the_class_range(case):
    tree, states = case
    reward = tree(states)
    r_min, r_max = float(tree.class_values.min()), float(tree.class_values.max())
    slack = 1e-5 * max(1.0, abs(r_min), abs(r_max))
    assert bool(torch.isfinite(reward).all())
    assert bool(((reward >= r_min - slack) & (reward <= r_max + slack)).all())


@settings(max_examples=100, deadline=None)
@given(trees_and_states())
def test_hard_reward_is_one_of_the_class_values(case):
    tree, states = case
    hard = tree.hard_reward(states)
    assert bool(torch.isin(hard, tree.class_values).all())


@settings(max_examples=100, deadline=None)
@given(trees_and_states())
def test_bottom_up_reward_equals_the_path_weighted_sum_of_leaf_rewards(case):
    # forward() mixes children's values bottom-up; path_probs() builds the leaf probabilities top-down in
    # log space. Both are the model's one definition of the reward, so they must agree everywhere.
    tree, states = case
    path_weighted = tree.path_probs(states) @ tree.leaf_rewards()
    scale = max(1.0, float(tree.class_values.abs().max()))
    torch.testing.assert_close(tree(states), path_weighted, atol=1e-5 * scale, rtol=1e-5)
