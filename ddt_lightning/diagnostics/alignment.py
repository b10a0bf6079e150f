"""The alignment report: how closely a trained reward matches the true reward on held-out data.

:func:`alignment_report` computes the numbers as a plain dict (the layout of ``alignment/report.json``) and
:func:`headline_metrics` flattens its headline numbers into ``test/*`` metrics. The hard-reward numbers
(``hard`` accuracy and EPIC, soft against hard) are there only for a network with a hard reward.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from ddt_lightning.data.batches import PairBatches, TrajectoryBatches
from ddt_lightning.diagnostics.effective import (
    EffectiveTree, effective_hard_reward, effective_sentence, effective_soft_reward, effective_summary, effective_tree,
)
from ddt_lightning.diagnostics.epic import StateReward, epic_distance
from ddt_lightning.diagnostics.held_out import HeldOutData
from ddt_lightning.diagnostics.reliance import feature_reliance, reliance_findings
from ddt_lightning.metrics import finite_or_none, kendall_tau, pearson, spearman
from ddt_lightning.preference import preference_scores, snippet_returns
from ddt_lightning.reward_nets import RewardNet
from ddt_lightning.tree import SoftDecisionTree

# Kendall's tau is O(N^2) in memory, so per-state correlations use at most this many states.
MAX_CORRELATION_STATES = 2000
# EPIC's canonicalisation averages over this many sampled coverage states.
EPIC_COVERAGE_STATES = 512
# Finite-difference step for the true reward's sensitivity, as a fraction of each feature's spread.
TRUE_REWARD_STEP = 0.05


def _subsample(ids: torch.Tensor, count: int, seed: int) -> torch.Tensor:
    if ids.numel() <= count:
        return ids
    return ids[torch.randperm(ids.numel(), generator=torch.Generator().manual_seed(seed))[:count]]


def _correlations(predicted: torch.Tensor, true: torch.Tensor) -> dict[str, float | None]:
    return {"pearson": finite_or_none(pearson(predicted, true)),
            "spearman": finite_or_none(spearman(predicted, true)),
            "kendall": finite_or_none(kendall_tau(predicted, true))}


def _rewards(net: RewardNet) -> dict[str, Callable[[torch.Tensor], torch.Tensor]]:
    """The network's readings of a state: ``soft`` always, ``hard`` where it has one."""
    return {"soft": net, "hard": net.hard_reward} if net.has_hard_reward else {"soft": net}


def round_to_values(rewards: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Round each reward ``[N]`` to the nearest of ``values [V]``."""
    return values[(rewards[:, None] - values[None, :]).abs().argmin(-1)]


def hard_reward_values(net: RewardNet, hard: torch.Tensor) -> torch.Tensor:
    """The values a hard reward can take: a tree's class values, else the distinct values seen in ``hard``."""
    return net.class_values if isinstance(net, SoftDecisionTree) else torch.unique(hard)


@torch.no_grad()
def held_out_returns(net: RewardNet, data: HeldOutData) -> tuple[torch.Tensor, torch.Tensor]:
    """Predicted (soft) and true returns ``[N]`` of the held-out trajectories."""
    ids = data.test_trajectories
    batch = TrajectoryBatches(data.trajectories, ids)[torch.arange(ids.numel())]
    return snippet_returns(net(batch["states"].flatten(2)), batch["mask"]), batch["true_returns"]


@torch.no_grad()
def alignment_report(
    net: RewardNet,
    data: HeldOutData,
    true_state_reward: Callable[[torch.Tensor], torch.Tensor | None] | None = None,
    gamma: float = 0.99,
    seed: int = 0,
    effective: EffectiveTree | None = None,
) -> dict[str, Any]:
    """Preference accuracy, return and per-state correlations, EPIC, feature reliance, and soft against hard.

    ``true_state_reward`` maps states ``[N, *S]`` to the true reward (or ``None``); it is needed only
    for the true reward's feature reliance.  Everything else uses the stored true rewards.  A tree's
    ``effective`` tree (:func:`training_effective_tree`) is found here when not given.
    """
    trajectories = data.trajectories
    flat = trajectories.states.flatten(1)
    rewards = _rewards(net)
    report: dict[str, Any] = {"held_out": "test split", "reward_net": type(net).__name__,
                              "num_test_states": int(data.test_states.numel()),
                              "num_test_trajectories": int(data.test_trajectories.numel())}

    pairs = test_pair_batch(data)
    report["pref_acc"] = {name: pair_accuracy(reward, pairs) for name, reward in rewards.items()}

    if data.state_true_reward is not None:
        report["returns"] = _correlations(*held_out_returns(net, data))
        sample = _subsample(data.test_states, MAX_CORRELATION_STATES, seed)
        report["state_rewards"] = _correlations(net(flat[sample]), data.state_true_reward[sample])
        epic = {name: held_out_epic(reward, data, gamma, seed) for name, reward in rewards.items()}
        report["epic_distance"] = {**epic, "gamma": gamma,
                                   "coverage_states": int(_epic_coverage(data, seed).numel()),
                                   "transitions": int(data.transitions.shape[0])}

    if net.has_hard_reward:
        test_flat = flat[data.test_states]
        soft, hard = net(test_flat), net.hard_reward(test_flat)
        report["soft_vs_hard"] = {
            "agreement": float((round_to_values(soft, hard_reward_values(net, hard)) == hard).double().mean()),
            "mean_gap": float((soft - hard).abs().double().mean()),
        }

    if isinstance(net, SoftDecisionTree):
        report["effective_tree"] = effective_section(net, data, pairs, report["pref_acc"]["hard"], effective)
    if len(trajectories.state_shape) == 1:
        report["feature_reliance"] = _reliance_section(net, data, true_state_reward)
    return report


def training_effective_tree(tree: SoftDecisionTree, data: HeldOutData) -> EffectiveTree:
    """The effective tree on the training states: the one ``tree.txt``, the figures and the report show."""
    return effective_tree(tree, data.trajectories.states[data.train_states].flatten(1))


def effective_section(tree: SoftDecisionTree, data: HeldOutData, pairs: dict[str, torch.Tensor],
                      full_hard_accuracy: float, effective: EffectiveTree | None = None) -> dict[str, Any]:
    """The effective tree (found on the training states unless given) and its fidelity and accuracy on the held-out
    data (``pairs``: :func:`test_pair_batch`; ``full_hard_accuracy``: the full tree's hard reading's on them)."""
    flat = data.trajectories.states.flatten(1)
    effective = training_effective_tree(tree, data) if effective is None else effective
    section = effective_summary(tree, effective, flat[data.test_states])
    section["pref_acc_full_hard"] = full_hard_accuracy
    section["pref_acc_effective"] = pair_accuracy(lambda states: effective_hard_reward(tree, effective, states), pairs)
    # Its soft reading too (the full tree's soft test/pref_acc is the report's pref_acc.soft), so each reading can be
    # set against the full tree's same reading.
    section["pref_acc_effective_soft"] = pair_accuracy(lambda states: effective_soft_reward(tree, effective, states),
                                                       pairs)
    section["sentence"] = effective_sentence(section)
    return section


def test_pair_batch(data: HeldOutData) -> dict[str, torch.Tensor]:
    """Every test pair in one batch (``states [M, 2, L, *S]``, ``mask``, ``labels``)."""
    return PairBatches(data.trajectories, data.test_pairs)[torch.arange(len(data.test_pairs))]


@torch.no_grad()
def pair_accuracy(reward: Callable[[torch.Tensor], torch.Tensor], pairs: dict[str, torch.Tensor]) -> float:
    """The share of a pair batch's decided labels that a per-state reward's snippet returns agree with."""
    returns = snippet_returns(reward(pairs["states"].flatten(3)), pairs["mask"])
    correct, count = preference_scores(returns[:, 0], returns[:, 1], pairs["labels"])
    return float(correct / count)


def _epic_coverage(data: HeldOutData, seed: int) -> torch.Tensor:
    """The test states EPIC's canonicalisation averages over."""
    return _subsample(data.test_states, EPIC_COVERAGE_STATES, seed + 1)


@torch.no_grad()
def held_out_epic(reward: Callable[[torch.Tensor], torch.Tensor], data: HeldOutData, gamma: float = 0.99,
                  seed: int = 0) -> float | None:
    """EPIC distance of a per-state reward (of flattened states) to the stored true reward over the test
    transitions (``None`` when undefined)."""
    flat = data.trajectories.states.flatten(1)
    # Both rewards are functions of the state, looked up by state id.
    true_of_ids = StateReward(lambda ids: data.state_true_reward[ids])
    learned_of_ids = StateReward(lambda ids: reward(flat[ids]))
    return finite_or_none(epic_distance(learned_of_ids, true_of_ids, data.transitions[:, 0], data.transitions[:, 1],
                                         _epic_coverage(data, seed), gamma))


def _reliance_section(net: RewardNet, data: HeldOutData,
                      true_state_reward: Callable[[torch.Tensor], torch.Tensor | None] | None) -> dict[str, Any]:
    """Reliance shares of the learned and true reward on held-out states and over the data's range."""
    names = data.feature_names
    held_out = data.trajectories.states[data.test_states]
    spread = held_out.std(0)
    low, high = held_out.min(0).values, held_out.max(0).values
    generator = torch.Generator().manual_seed(0)
    box = low + torch.rand(held_out.shape, generator=generator, dtype=held_out.dtype) * (high - low)
    section: dict[str, Any] = {"method": "share of mean |dr/dx_f| * std(x_f); true reward by central differences "
                                         f"with step {TRUE_REWARD_STEP} * std(x_f)"}
    learned = feature_reliance(net, held_out, spread)
    learned_box = feature_reliance(net, box, spread)
    true = true_box = None
    if true_state_reward is not None and true_state_reward(held_out[:1]) is not None:
        true = feature_reliance(true_state_reward, held_out, spread, finite_difference=TRUE_REWARD_STEP)
        true_box = feature_reliance(true_state_reward, box, spread, finite_difference=TRUE_REWARD_STEP)
    section["held_out_states"] = {"learned": dict(zip(names, learned.tolist())),
                                  "true": None if true is None else dict(zip(names, true.tolist()))}
    section["data_range"] = {"learned": dict(zip(names, learned_box.tolist())),
                             "true": None if true_box is None else dict(zip(names, true_box.tolist()))}
    findings = reliance_findings(names, learned, true)
    if true is not None and true_box is not None:
        for feature, name in enumerate(names):
            if float(true[feature]) == 0.0 and float(true_box[feature]) > 0.0:
                findings.append(
                    f"The true reward depends on {name} only away from the held-out states (share "
                    f"{float(true_box[feature]):.2f} over the range the data covers, 0.00 at held-out states), so "
                    f"the preferences say little about it; the learned reward's share there is "
                    f"{float(learned_box[feature]):.2f}."
                )
    section["findings"] = findings
    return section


def headline_metrics(report: dict[str, Any], prefix: str = "test/") -> dict[str, float]:
    """The report's headline numbers as flat metrics (``test/epic_distance``, ``test/reward_pearson``, ...)."""
    metrics = {}
    if "epic_distance" in report:
        metrics["epic_distance"] = report["epic_distance"]["soft"]
        if "hard" in report["epic_distance"]:
            metrics["epic_distance_hard"] = report["epic_distance"]["hard"]
    for section, name in (("returns", "return"), ("state_rewards", "reward")):
        for key, value in report.get(section, {}).items():
            if not (section == "returns" and key == "spearman"):  # the module logs test/return_spearman
                metrics[f"{name}_{key}"] = value
    if "soft_vs_hard" in report:
        metrics["soft_hard_agreement"] = report["soft_vs_hard"]["agreement"]
        metrics["soft_hard_gap"] = report["soft_vs_hard"]["mean_gap"]
    if "effective_tree" in report:
        effective = report["effective_tree"]
        metrics["effective_nodes"] = effective["effective_internal_nodes"]
        metrics["effective_agreement"] = effective["hard_agreement"]
        metrics["pref_acc_effective"] = effective["pref_acc_effective"]
        metrics["pref_acc_effective_soft"] = effective["pref_acc_effective_soft"]
    reliance = report.get("feature_reliance", {}).get("held_out_states", {})
    for name, share in (reliance.get("learned") or {}).items():
        metrics[f"reliance_{name}"] = share
    return {f"{prefix}{key}": float(value) for key, value in metrics.items() if value is not None}
