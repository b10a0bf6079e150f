"""EPIC distance, feature reliance and the alignment report."""

import math

import pytest
import torch

from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.diagnostics.epic import canonicalize, epic_distance, state_reward_as_transition
from ddt_lightning.diagnostics.held_out import HeldOutData
from ddt_lightning.diagnostics.reliance import feature_reliance, reliance_findings
from ddt_lightning.metrics import pearson
from ddt_lightning.tree import SoftDecisionTree

GAMMA = 0.9


def transition_reward(states, next_states):
    weights = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    next_weights = torch.tensor([0.3, 1.0, -1.0], dtype=torch.float64)
    return states @ weights + torch.tanh(next_states @ next_weights) + (states * next_states).sum(-1)


@pytest.fixture
def transitions():
    generator = torch.Generator().manual_seed(0)
    states = torch.randn(400, 3, generator=generator, dtype=torch.float64)
    next_states = states + 0.3 * torch.randn(400, 3, generator=generator, dtype=torch.float64)
    coverage = torch.randn(150, 3, generator=generator, dtype=torch.float64)
    return states, next_states, coverage


def test_epic_of_a_positive_affine_transform_is_zero(transitions):
    affine = lambda s, n: 2.5 * transition_reward(s, n) + 3.0  # noqa: E731
    assert epic_distance(transition_reward, affine, *transitions, gamma=GAMMA) < 1e-6


def test_epic_of_a_potential_shaped_copy_is_zero(transitions):
    potential = lambda s: 3.0 * (torch.sin(s).sum(-1) + s[:, 0] ** 2)  # noqa: E731
    shaped = lambda s, n: transition_reward(s, n) + GAMMA * potential(n) - potential(s)  # noqa: E731
    assert pearson(transition_reward(*transitions[:2]), shaped(*transitions[:2])) < 0.9  # shaping does change R
    assert epic_distance(transition_reward, shaped, *transitions, gamma=GAMMA) < 1e-6


def test_epic_of_the_negation_is_one(transitions):
    negated = lambda s, n: -transition_reward(s, n)  # noqa: E731
    assert abs(epic_distance(transition_reward, negated, *transitions, gamma=GAMMA) - 1.0) < 1e-6


def test_epic_of_state_rewards_is_the_pearson_distance_over_next_states(transitions):
    # For R(s, s') = r(s) the canonical reward is gamma * (r(s') - E r): hand-derived from the definition.
    states, next_states, coverage = transitions
    first, second = (lambda s: s[:, 0] + s[:, 1] ** 2), (lambda s: s[:, 0] - s[:, 2])
    generic = canonicalize(lambda s, n: first(s), states, next_states, coverage, GAMMA)
    assert torch.allclose(generic, GAMMA * (first(next_states) - first(coverage).mean()))
    closed_form = canonicalize(state_reward_as_transition(first), states, next_states, coverage, GAMMA)
    assert torch.allclose(closed_form, generic)
    expected = math.sqrt((1 - pearson(first(next_states), second(next_states))) / 2)
    distance = epic_distance(state_reward_as_transition(first), state_reward_as_transition(second), *transitions,
                             gamma=GAMMA)
    assert abs(distance - expected) < 1e-9
    assert 0.2 < distance < 0.8


def test_reliance_shares_sum_to_one_and_follow_the_slopes():
    states = torch.randn(300, 3, generator=torch.Generator().manual_seed(0))
    linear = lambda x: 2.0 * x[:, 0] + x[:, 1]  # noqa: E731
    spread = torch.tensor([1.0, 1.0, 2.0])
    for step in (None, 0.1):
        shares = feature_reliance(linear, states, spread, finite_difference=step)
        assert abs(float(shares.sum()) - 1.0) < 1e-9
        assert torch.allclose(shares, torch.tensor([2 / 3, 1 / 3, 0.0], dtype=shares.dtype), atol=1e-5)
    # The spread weights the slope: feature 1 twice as spread counts as much as feature 0.
    shares = feature_reliance(linear, states, torch.tensor([1.0, 2.0, 1.0]))
    assert torch.allclose(shares, torch.tensor([0.5, 0.5, 0.0], dtype=shares.dtype), atol=1e-6)


def test_a_tree_that_uses_only_feature_zero_relies_on_it():
    torch.manual_seed(0)
    tree = SoftDecisionTree(3, depth=2)
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.tensor([[3.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
        tree.leaf_logits.normal_()
    states = torch.randn(500, 3)
    shares = feature_reliance(tree, states, states.std(0))
    # Features 1 and 2 have zero weight at every node, so their gradient, and share, is exactly zero.
    torch.testing.assert_close(shares, torch.tensor([1.0, 0.0, 0.0], dtype=shares.dtype), rtol=0, atol=1e-12)


def test_reliance_findings_flag_what_the_learned_reward_ignores():
    names = ("cart_position", "pole_angle")
    findings = reliance_findings(names, torch.tensor([0.02, 0.98]), torch.tensor([0.4, 0.6]))
    assert findings[0] == "The learned reward relies most on pole_angle (share 0.98)."
    assert "It largely ignores cart_position (share 0.02, 49.0x less than pole_angle)." in findings
    assert ("The learned reward ignores cart_position, which the true reward uses (share 0.02 against 0.40)."
            in findings)
    balanced = reliance_findings(names, torch.tensor([0.45, 0.55]), torch.tensor([0.5, 0.5]))
    assert balanced == ["The learned reward relies most on pole_angle (share 0.55)."]


def test_reliance_averages_the_size_of_each_slope_and_steps_each_feature_by_its_spread():
    # d/dx0 of x0^2 + x1 is 2 x0 = +-2 on states at x0 = +-1: size 2 against x1's 1, though the signed slopes cancel.
    states = torch.tensor([[1.0, 0.0], [-1.0, 0.5], [1.0, 1.0], [-1.0, 2.0]])
    shares = feature_reliance(lambda x: x[:, 0] ** 2 + x[:, 1], states, torch.ones(2))
    torch.testing.assert_close(shares, torch.tensor([2 / 3, 1 / 3], dtype=torch.float64))
    # A step at x0 = 0 seen from x0 = +-0.3: a step of 0.05 * spread 10 = 0.5 crosses it, so the slope is
    # 1 / (2 * 0.5) = 1, times spread 10, against x1's slope 1 times spread 1.
    near_step = torch.tensor([[0.3, 0.0], [-0.3, 1.0]])
    shares = feature_reliance(lambda x: (x[:, 0] > 0).float() + x[:, 1], near_step, torch.tensor([10.0, 1.0]),
                              finite_difference=0.05)
    torch.testing.assert_close(shares, torch.tensor([10 / 11, 1 / 11], dtype=torch.float64))


def test_a_feature_the_learned_reward_uses_and_the_true_one_barely_does_is_said():
    findings = reliance_findings(["cart_position", "pole_angle"], torch.tensor([0.5, 0.5]), torch.tensor([0.99, 0.01]))
    assert findings[-1] == ("The learned reward uses pole_angle, which the true reward barely uses on these states "
                            "(share 0.50 against 0.01).")
    assert not any("ignores cart_position" in finding for finding in findings)


LITERAL_REPORT = {
    "held_out": "test split", "num_test_trajectories": 4, "num_test_states": 40, "reward_net": "SoftDecisionTree",
    "pref_acc": {"soft": 0.8, "hard": 0.75},
    "epic_distance": {"soft": 0.11, "hard": 0.12, "gamma": 0.99, "coverage_states": 40, "transitions": 36},
    "returns": {"pearson": 0.1, "spearman": 0.2, "kendall": 0.3},
    "state_rewards": {"pearson": 0.4, "spearman": 0.5, "kendall": 0.6},
    "soft_vs_hard": {"agreement": 0.9, "mean_gap": 0.05},
    "effective_tree": {"sentence": "depth 2 (3 nodes) reads as 1 nodes, with 99.0% agreement", "threshold": 0.99,
                       "effective_internal_nodes": 1, "hard_agreement": 0.99, "pref_acc_effective": 0.74,
                       "pref_acc_full_hard": 0.75, "pref_acc_effective_soft": 0.7},
    "feature_reliance": {"method": "m", "held_out_states": {"learned": {"x": 0.25, "v": 0.75}, "true": None},
                         "data_range": {"learned": {"x": 0.5, "v": 0.5}, "true": None}, "findings": []},
}


def test_the_headline_metrics_are_each_report_numbers_own():
    from ddt_lightning.diagnostics.alignment import headline_metrics

    assert headline_metrics(LITERAL_REPORT) == {
        "test/epic_distance": 0.11, "test/epic_distance_hard": 0.12,
        "test/return_pearson": 0.1, "test/return_kendall": 0.3,  # return_spearman is the module's own metric
        "test/reward_pearson": 0.4, "test/reward_spearman": 0.5, "test/reward_kendall": 0.6,
        "test/soft_hard_agreement": 0.9, "test/soft_hard_gap": 0.05,
        "test/effective_nodes": 1.0, "test/effective_agreement": 0.99, "test/pref_acc_effective": 0.74,
        "test/pref_acc_effective_soft": 0.7, "test/reliance_x": 0.25, "test/reliance_v": 0.75}


def test_the_markdown_report_puts_each_number_in_its_column():
    from ddt_lightning.diagnostics.markdown import report_markdown

    page = report_markdown(LITERAL_REPORT)
    assert "| preference accuracy | 0.800 | 0.750 |" in page
    assert "| EPIC distance to the true reward (0 same, 1 opposite) | 0.110 | 0.120 |" in page
    assert "| held-out trajectory returns | 0.100 | 0.200 | 0.300 |" in page
    assert "| per-state rewards | 0.400 | 0.500 | 0.600 |" in page
    assert ("preference accuracy 0.740 against 0.750 for the full tree's hard reward (soft rewards: 0.700 against "
            "0.800)") in page
    assert "| x | 0.250 | n/a | 0.500 | n/a |" in page


def test_held_out_epic_reads_the_transitions_in_their_direction():
    from ddt_lightning.diagnostics.alignment import held_out_epic

    # One trajectory through states 0, 1, 2, 3 with true reward x^2; the learned reward differs only at state 0.
    # R(s, s') = r(s) canonicalises to gamma (r(s') - E r): only the states transitions lead to count, and state 0
    # is none of them, so the distance is 0 (read the other way round, state 0 counts and it is not).
    states = torch.tensor([[[0.0], [1.0], [2.0], [3.0]]])
    data = HeldOutData(TrajectorySet.from_padded(states), torch.arange(4), torch.arange(4), torch.arange(1), None,
                       torch.tensor([[0, 1], [1, 2], [2, 3]]), torch.tensor([0.0, 1.0, 4.0, 9.0]), ("x",))
    learned = held_out_epic(lambda x: torch.where(x[:, 0] == 0, 7.0, x[:, 0] ** 2), data)
    assert learned == pytest.approx(0.0, abs=1e-6)
    assert held_out_epic(lambda x: -x[:, 0] ** 2, data) == pytest.approx(1.0, abs=1e-6)


def test_the_effective_tree_is_found_on_the_training_states_and_judged_on_the_held_out_ones():
    from ddt_lightning.diagnostics.alignment import effective_section, test_pair_batch

    # Training states at x = 1, 2 all go left at the root (x > 0), which therefore goes; the held-out states are
    # half left (x = 1, 2: reward 1) and half right (x = -1, -2: reward 0) of it.
    tree = SoftDecisionTree(1, depth=1, beta=10.0)
    with torch.no_grad():
        tree.nodes.weight.fill_(1.0)
        tree.nodes.bias.zero_()
        tree.leaf_logits.copy_(torch.tensor([[0.0, 4.0], [4.0, 0.0]]))
    trajectories = TrajectorySet.from_padded(torch.tensor([[[1.0], [2.0]], [[-1.0], [-2.0]], [[1.0], [2.0]]]))
    pairs = PreferencePairs(torch.tensor([[1, 2]]), torch.zeros(1, 2, dtype=torch.long), torch.full((1, 2), 2),
                            torch.tensor([0.0]))
    data = HeldOutData(trajectories, torch.tensor([0, 1]), torch.tensor([2, 3, 4, 5]), torch.tensor([1, 2]), pairs,
                       torch.tensor([[2, 3], [4, 5]]), None, ("x",))
    section = effective_section(tree, data, test_pair_batch(data), 1.0)
    # One leaf (reward 1) in place of the root: it agrees with the full tree on the held-out states right of 0 only.
    assert (section["effective_internal_nodes"], section["effective_leaves"]) == (0, 1)
    assert section["hard_agreement"] == 0.5


def test_reliance_over_the_data_range_samples_the_box_and_a_feature_the_true_reward_never_uses_gets_no_finding():
    from ddt_lightning.diagnostics.alignment import _reliance_section

    # 1,000 held-out states whose features are 0, or 1 in a tenth of them (x0 in states 0-99, x1 in 100-199).
    states = torch.zeros(1000, 2)
    states[:100, 0] = 1.0
    states[100:200, 1] = 1.0
    data = HeldOutData(TrajectorySet.from_padded(states[:, None]), torch.arange(1000), torch.arange(1000),
                       torch.arange(1000), None, torch.zeros(0, 2, dtype=torch.long), None, ("x0", "x1"))
    # relu(x0 - 0.5) has slope 1 where x0 > 0.5: a tenth of the held-out states, half of the box [0, 1]^2; x1's
    # slope is 1 everywhere. Both spreads are equal, so the shares are [0.1, 1] / 1.1 and [0.5, 1] / 1.5.
    section = _reliance_section(lambda x: torch.relu(x[:, 0] - 0.5) + x[:, 1], data, lambda x: x[:, 0])
    assert section["held_out_states"]["learned"]["x0"] == pytest.approx(1 / 11, abs=1e-6)
    assert section["data_range"]["learned"]["x0"] == pytest.approx(1 / 3, abs=0.02)
    # The true reward (x0 alone) never moves with x1, on the held-out states or over the range: nothing to say.
    assert section["data_range"]["true"]["x1"] == 0.0
    assert not any("only away from the held-out states" in finding for finding in section["findings"])
