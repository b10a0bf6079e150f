"""Diagnostics of reward networks that are not trees: soft numbers always, hard ones only with a hard reward."""

import json

import pytest
import torch
from torch import nn

from ddt_lightning.diagnostics import alignment_report, held_out_data, report_markdown
from ddt_lightning.diagnostics.outputs import diagnostic_figures, write_diagnostics
from ddt_lightning.reward_nets import RewardNet
from test_diagnostics_outputs import TinyImages

NOTE = "Tree figures, rules and tree.json need a SoftDecisionTree; {} is not one, so they are skipped."


class LinearReward(RewardNet):
    """``r(x) = w . x``: a reward network with no hard reading and no tree."""

    def __init__(self, weight: list[float]) -> None:
        super().__init__(len(weight))
        self.weight = nn.Parameter(torch.tensor(weight))

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        return states @ self.weight


class ThresholdReward(LinearReward):
    """``w . x`` with the hard reading ``1 if w . x > 0 else 0``."""

    has_hard_reward = True

    def hard_reward(self, states: torch.Tensor) -> torch.Tensor:
        return (self(states) > 0).float()


@pytest.fixture(scope="module")
def cartpole(tiny_cartpole):
    return tiny_cartpole.data()


@torch.no_grad()
def hand_pref_acc(reward, datamodule) -> float:
    """Share of decided test pairs whose summed snippet rewards order the sides as the label does."""
    trajectories, pairs = datamodule.trajectories, datamodule.split_pairs("test")
    right = total = 0.0
    for i in range(len(pairs)):
        returns = []
        for side in range(2):
            start, length = int(pairs.start[i, side]), int(pairs.length[i, side])
            ids = trajectories.state_index[pairs.trajectory[i, side], start:start + length]
            returns.append(float(reward(trajectories.states[ids]).sum()))
        if float(pairs.labels[i]) != 0.5:
            total += 1
            right += 0.5 if returns[0] == returns[1] else float((returns[0] > returns[1]) == (pairs.labels[i] > 0.5))
    return right / total


def test_a_reward_without_a_hard_reading_gets_soft_numbers_and_one_note(cartpole, tmp_path):
    net = LinearReward([0.0, -1.0])  # leans on the pole angle only
    diagnostics = write_diagnostics(net, cartpole, tmp_path)
    # No tree files and no tree figures: the reward maps and the returns, and the report.
    assert set(diagnostics.files) == {"figures/reward_maps.png", "figures/returns_scatter.png",
                                      "alignment/report.json", "alignment/report.md"}
    assert not (tmp_path / "tree.txt").exists() and not (tmp_path / "tree.json").exists()
    assert diagnostics.rules == ""
    note = NOTE.format("LinearReward")
    assert diagnostics.notes == (note,)
    report = json.loads((tmp_path / "alignment/report.json").read_text())
    assert report["notes"] == [note] and report["reward_net"] == "LinearReward"
    # Soft numbers only, the accuracy as worked out pair by pair.
    assert report["pref_acc"] == {"soft": pytest.approx(hand_pref_acc(net, cartpole), rel=1e-6)}
    assert {"soft", "gamma"} <= set(report["epic_distance"]) and "hard" not in report["epic_distance"]
    assert "soft_vs_hard" not in report
    assert not any("hard" in key for key in diagnostics.metrics)
    assert diagnostics.metrics["test/epic_distance"] == report["epic_distance"]["soft"]
    # r = -pole_angle: all of its slope is on the pole angle.
    assert report["feature_reliance"]["held_out_states"]["learned"] == {"cart_position": 0.0, "pole_angle": 1.0}
    markdown = (tmp_path / "alignment/report.md").read_text()
    assert markdown.count(note) == 1
    assert "| measure | soft |\n|---|---|\n" in markdown and "Soft and hard" not in markdown


def test_reward_maps_of_a_reward_without_a_hard_reading_have_no_hard_panel(cartpole):
    figures = dict(diagnostic_figures(LinearReward([1.0, 1.0]), cartpole))
    maps = figures["figures/reward_maps.png"]
    # The zoomed row, then the full range: a soft and a true panel in each, no hard one.
    assert [axes.get_title().split(",")[0] for axes in maps.axes if axes.get_title()] == [
        "learned soft reward", "true reward", "learned soft reward", "true reward"]


def test_a_hard_reading_that_is_not_a_tree_gets_the_hard_numbers(cartpole):
    net = ThresholdReward([2.0, 5.0])
    data = held_out_data(cartpole)
    report = alignment_report(net, data, cartpole.true_state_reward)
    assert report["pref_acc"] == {"soft": pytest.approx(hand_pref_acc(net, cartpole), rel=1e-6),
                                  "hard": pytest.approx(hand_pref_acc(net.hard_reward, cartpole), rel=1e-6)}
    assert set(report["epic_distance"]) >= {"soft", "hard"}
    soft = data.trajectories.states[data.test_states] @ torch.tensor([2.0, 5.0])
    assert bool((soft > 0).any()) and bool((soft <= 0).any())  # both hard values occur
    # The soft reward rounds to the nearer of the hard values {0, 1}: to 1 above 0.5, where the hard one is 1 above 0.
    disagree = ((soft > 0) & (soft <= 0.5)).double().mean()
    assert 0 < float(disagree) < 1
    assert report["soft_vs_hard"]["agreement"] == pytest.approx(1 - float(disagree), abs=1e-12)
    gap = (soft - (soft > 0).float()).abs().double().mean()
    assert report["soft_vs_hard"]["mean_gap"] == pytest.approx(float(gap), rel=1e-6)
    assert "| measure | soft | hard |" in report_markdown(report)


def test_images_with_a_reward_that_is_not_a_tree_get_the_class_rewards(tmp_path):
    net = LinearReward([1.0] * 20)
    diagnostics = write_diagnostics(net, TinyImages(), tmp_path)
    assert set(diagnostics.files) == {"figures/class_rewards.png", "figures/returns_scatter.png",
                                      "alignment/report.json", "alignment/report.md"}
    assert diagnostics.notes == (NOTE.format("LinearReward"),)
