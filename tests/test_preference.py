"""The Bradley-Terry loss and preference accuracy against hand-computed values."""

import math

import pytest
import torch

from conftest import THIRDS_STATES, thirds_tree
from ddt_lightning.checks import ConfigError
from ddt_lightning.preference import (
    bradley_terry_loss,
    pair_returns,
    preference_accuracy,
    preference_loss,
    preference_scores,
    snippet_returns,
)
from ddt_lightning.reward_nets import RewardNet
from ddt_lightning.tree import SoftDecisionTree


def nll(d, y):
    """-[y log s(d) + (1 - y) log(1 - s(d))], the Bradley-Terry loss of one pair with return difference d."""
    p = 1 / (1 + math.exp(-d))
    return -(y * math.log(p) + (1 - y) * math.log(1 - p))


def test_bradley_terry_loss_matches_hand_computation_including_ties():
    returns_a = torch.tensor([3.0, 1.0, 2.0])
    returns_b = torch.tensor([1.0, 1.5, 2.0])
    labels = torch.tensor([1.0, 0.0, 0.5])
    # Per pair: -[y log s(d) + (1 - y) log(1 - s(d))] with d = R_a - R_b.
    expected = (nll(2.0, 1.0) + nll(-0.5, 0.0) + nll(0.0, 0.5)) / 3
    assert bradley_terry_loss(returns_a, returns_b, labels).item() == pytest.approx(expected, rel=1e-6)


def test_bradley_terry_loss_is_stable_for_huge_return_gaps():
    loss = bradley_terry_loss(torch.tensor([0.0]), torch.tensor([1e4]), torch.tensor([1.0]))
    # log(1 + e^{1e4}) ~ 1e4; a naive log(sigmoid) would give inf.
    assert loss.item() == pytest.approx(1e4, rel=1e-6)


def test_preference_accuracy_skips_ties_and_halves_predicted_ties():
    returns_a = torch.tensor([2.0, 0.0, 1.0, 5.0])
    returns_b = torch.tensor([1.0, 1.0, 1.0, 0.0])
    labels = torch.tensor([1.0, 1.0, 0.0, 0.5])
    # Pair 0 right, pair 1 wrong, pair 2 predicted tie (half), pair 3 is a labelled tie (skipped).
    assert preference_accuracy(returns_a, returns_b, labels).item() == pytest.approx(1.5 / 3)


def test_snippet_returns_ignore_padding():
    rewards = torch.tensor([[1.0, 2.0, 100.0], [0.5, 0.5, 0.5]])
    mask = torch.tensor([[True, True, False], [True, True, True]])
    assert snippet_returns(rewards, mask).tolist() == [3.0, 1.5]


def test_weighted_bradley_terry_loss_is_the_weighted_mean_of_the_pair_losses():
    returns_a, returns_b = torch.tensor([3.0, 1.0, 2.0]), torch.tensor([1.0, 1.5, 2.0])
    labels = torch.tensor([1.0, 0.0, 0.5])
    weights = torch.tensor([2.0, 0.0, 1.0])  # e.g. a bootstrap drew pair 0 twice and pair 1 never
    # (2 * nll(2, 1) + 0 * nll(-0.5, 0) + 1 * nll(0, 0.5)) / 3 = (2 * 0.126928 + 0.693147) / 3
    expected = (2 * nll(2.0, 1.0) + nll(0.0, 0.5)) / 3
    assert expected == pytest.approx(0.315668, abs=1e-6)
    assert bradley_terry_loss(returns_a, returns_b, labels, weights).item() == pytest.approx(expected, rel=1e-6)
    # Equal weights are the plain mean, whatever their scale.
    plain = bradley_terry_loss(returns_a, returns_b, labels)
    assert bradley_terry_loss(returns_a, returns_b, labels, torch.full((3,), 7.0)).item() == pytest.approx(plain.item())


def test_all_zero_weights_give_zero_loss_and_zero_gradient():
    returns_a = torch.tensor([1.0, -2.0], requires_grad=True)
    loss = bradley_terry_loss(returns_a, torch.zeros(2), torch.ones(2), torch.zeros(2))
    loss.backward()
    assert loss.item() == 0.0 and returns_a.grad.tolist() == [0.0, 0.0]


class StateSum(RewardNet):
    """r(x) = sum of the features: returns are easy to work out by hand."""

    def __init__(self, input_dim: int) -> None:
        super().__init__(input_dim)

    def forward(self, states):
        return states.sum(-1)


def hand_batch(weights=None):
    # Two pairs of snippets of up to 2 steps over 1-feature states; the second step of pair 1's side b is padding.
    batch = {
        "states": torch.tensor([[[[1.0], [2.0]], [[0.5], [0.5]]], [[[0.0], [1.0]], [[3.0], [99.0]]]]),
        "mask": torch.tensor([[[True, True], [True, True]], [[True, True], [True, False]]]),
        "labels": torch.tensor([1.0, 0.0]),
    }
    return batch if weights is None else {**batch, "weights": weights}


def test_pair_returns_sum_each_snippets_rewards_over_its_real_steps():
    assert pair_returns(StateSum(1), hand_batch()).tolist() == [[3.0, 1.0], [1.0, 3.0]]


def test_hard_returns_sum_the_hard_rewards_of_the_real_steps_only():
    # thirds_tree's hard rewards: x = 1 earns 2/3, x = 10 earns 1, x = -10 earns 1/3; side b's last step is padding.
    batch = {"states": torch.tensor([[[1.0, 10.0, 10.0], [10.0, -10.0, 99.0]]])[..., None],
             "mask": torch.tensor([[[True, True, True], [True, True, False]]]), "labels": torch.tensor([1.0])}
    returns = pair_returns(thirds_tree(), batch, hard=True)
    assert returns[0].tolist() == pytest.approx([2 / 3 + 1 + 1, 1 + 1 / 3])


def test_hard_returns_of_the_same_classes_in_another_order_are_a_predicted_tie():
    tree = thirds_tree()
    batch = {"states": torch.tensor([THIRDS_STATES])[..., None], "mask": torch.ones(1, 2, 5, dtype=torch.bool),
             "labels": torch.tensor([1.0])}
    returns = pair_returns(tree, batch, hard=True)
    # Both snippets earn 2/3 + 1 + 1 + 1/3 + 1/3 = 10/3, in another order.
    assert returns[0, 0].item() == returns[0, 1].item() == pytest.approx(10 / 3)
    # So the hard reading predicts a tie: half right, not a coin flip of float rounding.
    assert preference_scores(returns[:, 0], returns[:, 1], batch["labels"])[0].item() == 0.5


def test_preference_loss_is_bradley_terry_on_the_returns_weighted_when_the_batch_says():
    # Return differences 3 - 1 = 2 (label 1) and 1 - 3 = -2 (label 0): both pairs are ordered right.
    assert preference_loss(StateSum(1), hand_batch()).item() == pytest.approx(nll(2.0, 1.0), rel=1e-6)
    flipped = {**hand_batch(torch.tensor([1.0, 3.0])), "labels": torch.tensor([1.0, 1.0])}
    expected = (nll(2.0, 1.0) + 3 * nll(-2.0, 1.0)) / 4
    assert preference_loss(StateSum(1), flipped).item() == pytest.approx(expected, rel=1e-6)


def test_preference_loss_adds_the_balance_penalty_of_the_real_states():
    tree = SoftDecisionTree(input_dim=1, depth=1)
    batch = hand_batch()
    returns = pair_returns(tree, batch)
    real_states = torch.tensor([[1.0], [2.0], [0.5], [0.5], [0.0], [1.0], [3.0]])  # padding (99) left out
    expected = bradley_terry_loss(returns[:, 0], returns[:, 1], batch["labels"]) + 0.25 * tree.balance_penalty(
        real_states)
    assert preference_loss(tree, batch, balance_penalty=0.25).item() == pytest.approx(expected.item(), rel=1e-6)
    assert preference_loss(tree, batch, 0.25).item() != pytest.approx(preference_loss(tree, batch).item())


def test_the_balance_penalty_needs_a_tree():
    with pytest.raises(ConfigError, match=r"^balance_penalty must be 0 for a reward_net that is not a "
                                          r"SoftDecisionTree \(StateSum\) but got 0\.5\.$"):
        preference_loss(StateSum(1), hand_batch(), balance_penalty=0.5)
