"""The Bradley-Terry loss and preference accuracy against hand-computed values."""

import math

import pytest
import torch

from ddt_lightning.preference import bradley_terry_loss, preference_accuracy, snippet_returns


def test_bradley_terry_loss_matches_hand_computation_including_ties():
    returns_a = torch.tensor([3.0, 1.0, 2.0])
    returns_b = torch.tensor([1.0, 1.5, 2.0])
    labels = torch.tensor([1.0, 0.0, 0.5])
    # Per pair: -[y log s(d) + (1 - y) log(1 - s(d))] with d = R_a - R_b.
    def nll(d, y):
        p = 1 / (1 + math.exp(-d))
        return -(y * math.log(p) + (1 - y) * math.log(1 - p))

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
