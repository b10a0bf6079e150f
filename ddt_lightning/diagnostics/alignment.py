"""The alignment report: how closely a trained tree's reward matches the true reward on held-out data."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from ddt_lightning.data.batches import PairBatches, TrajectoryBatches
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.diagnostics.epic import StateReward, epic_distance
from ddt_lightning.diagnostics.reliance import feature_reliance, reliance_findings
from ddt_lightning.metrics import kendall_tau, pearson, spearman
from ddt_lightning.preference import preference_scores, snippet_returns
from ddt_lightning.tree import SoftDecisionTree

# Kendall's tau is O(N^2) in memory, so per-state correlations use at most this many states.
MAX_CORRELATION_STATES = 2000
# EPIC's canonicalisation averages over this many sampled coverage states.
EPIC_COVERAGE_STATES = 512
# Finite-difference step for the true reward's sensitivity, as a fraction of each feature's spread.
TRUE_REWARD_STEP = 0.05


@dataclass(frozen=True)
class HeldOutData:
    """What the diagnostics read from a datamodule: the trajectories and the ids of each split's parts.

    Attributes:
        trajectories: every trajectory of every split.
        train_states: ids ``[Ntr]`` of the training states (valid steps).
        test_states: ids ``[Nte]`` of the held-out (test) states.
        test_trajectories: ids of the test trajectories.
        test_pairs: the test preference pairs.
        transitions: ``[M, 2]`` state ids of consecutive held-out steps ``(s_t, s_t+1)``.
        state_true_reward: the stored true reward of each state ``[S]`` (``None`` when unknown).
        feature_names: one name per flattened input feature.
    """

    trajectories: TrajectorySet
    train_states: torch.Tensor
    test_states: torch.Tensor
    test_trajectories: torch.Tensor
    test_pairs: PreferencePairs
    transitions: torch.Tensor
    state_true_reward: torch.Tensor | None
    feature_names: tuple[str, ...]


def _valid_state_ids(trajectories: TrajectorySet, trajectory_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """State ids of the valid steps of some trajectories, and ids of their consecutive-step transitions ``[M, 2]``."""
    index = trajectories.state_index[trajectory_ids]
    steps = torch.arange(trajectories.horizon)
    valid = steps < trajectories.lengths[trajectory_ids, None]
    has_next = steps[:-1] < (trajectories.lengths[trajectory_ids, None] - 1)
    transitions = torch.stack((index[:, :-1][has_next], index[:, 1:][has_next]), dim=-1)
    return index[valid], transitions


def held_out_data(datamodule: Any) -> HeldOutData:
    """Collect the training and test parts of a :class:`~ddt_lightning.data.PreferenceDataModule`."""
    trajectories = datamodule.trajectories
    train_states, _ = _valid_state_ids(trajectories, datamodule.split_trajectory_ids("train"))
    test_ids = datamodule.split_trajectory_ids("test")
    test_states, transitions = _valid_state_ids(trajectories, test_ids)
    state_true_reward = None
    if trajectories.true_rewards is not None:
        valid = torch.arange(trajectories.horizon) < trajectories.lengths[:, None]
        state_true_reward = torch.zeros(trajectories.states.shape[0])
        state_true_reward[trajectories.state_index[valid]] = trajectories.true_rewards[valid].float()
    return HeldOutData(trajectories, train_states, test_states, test_ids, datamodule.split_pairs("test"),
                       transitions, state_true_reward, tuple(datamodule.feature_names))


def _subsample(ids: torch.Tensor, count: int, seed: int) -> torch.Tensor:
    if ids.numel() <= count:
        return ids
    return ids[torch.randperm(ids.numel(), generator=torch.Generator().manual_seed(seed))[:count]]


def _finite_or_none(value: float) -> float | None:
    # JSON has no NaN: an undefined number (constant rewards) is written as null.
    return value if math.isfinite(value) else None


def _correlations(predicted: torch.Tensor, true: torch.Tensor) -> dict[str, float | None]:
    return {"pearson": _finite_or_none(pearson(predicted, true)),
            "spearman": _finite_or_none(spearman(predicted, true)),
            "kendall": _finite_or_none(kendall_tau(predicted, true))}


def nearest_class_value(tree: SoftDecisionTree, rewards: torch.Tensor) -> torch.Tensor:
    """Round each reward ``[N]`` to the nearest of the tree's class values."""
    return tree.class_values[(rewards[:, None] - tree.class_values[None, :]).abs().argmin(-1)]


@torch.no_grad()
def held_out_returns(tree: SoftDecisionTree, data: HeldOutData) -> tuple[torch.Tensor, torch.Tensor]:
    """Predicted and true returns ``[N]`` of the held-out trajectories."""
    ids = data.test_trajectories
    batch = TrajectoryBatches(data.trajectories, ids)[torch.arange(ids.numel())]
    return snippet_returns(tree(batch["states"].flatten(2)), batch["mask"]), batch["true_returns"]


@torch.no_grad()
def alignment_report(
    tree: SoftDecisionTree,
    data: HeldOutData,
    true_state_reward: Callable[[torch.Tensor], torch.Tensor | None] | None = None,
    gamma: float = 0.99,
    seed: int = 0,
) -> dict[str, Any]:
    """Soft/hard preference accuracy, return and per-state correlations, EPIC, feature reliance, soft vs hard.

    ``true_state_reward`` maps states ``[N, *S]`` to the true reward (or ``None``); it is needed only
    for the true reward's feature reliance.  Everything else uses the stored true rewards.
    """
    trajectories = data.trajectories
    states = trajectories.states
    flat = states.flatten(1)
    report: dict[str, Any] = {"held_out": "test split", "num_test_states": int(data.test_states.numel()),
                              "num_test_trajectories": int(data.test_trajectories.numel())}

    pairs = PairBatches(trajectories, data.test_pairs)[torch.arange(len(data.test_pairs))]
    accuracy = {}
    for name, reward in (("soft", tree), ("hard", tree.hard_reward)):
        returns = snippet_returns(reward(pairs["states"].flatten(3)), pairs["mask"])
        correct, count = preference_scores(returns[:, 0], returns[:, 1], pairs["labels"])
        accuracy[name] = float(correct / count)
    report["pref_acc"] = accuracy

    if data.state_true_reward is not None:
        report["returns"] = _correlations(*held_out_returns(tree, data))
        sample = _subsample(data.test_states, MAX_CORRELATION_STATES, seed)
        report["state_rewards"] = _correlations(tree(flat[sample]), data.state_true_reward[sample])
        coverage = _subsample(data.test_states, EPIC_COVERAGE_STATES, seed + 1)
        # Both rewards are functions of the state, looked up by state id.
        true_of_ids = StateReward(lambda ids: data.state_true_reward[ids])
        epic = {}
        for name, reward in (("soft", tree), ("hard", tree.hard_reward)):
            learned_of_ids = StateReward(lambda ids, reward=reward: reward(flat[ids]))
            epic[name] = _finite_or_none(epic_distance(learned_of_ids, true_of_ids, data.transitions[:, 0],
                                                       data.transitions[:, 1], coverage, gamma))
        report["epic_distance"] = {**epic, "gamma": gamma, "coverage_states": int(coverage.numel()),
                                   "transitions": int(data.transitions.shape[0])}

    test_flat = flat[data.test_states]
    soft, hard = tree(test_flat), tree.hard_reward(test_flat)
    report["soft_vs_hard"] = {
        "agreement": float((nearest_class_value(tree, soft) == hard).double().mean()),
        "mean_gap": float((soft - hard).abs().double().mean()),
    }

    if len(trajectories.state_shape) == 1:
        report["feature_reliance"] = _reliance_section(tree, data, true_state_reward)
    return report


def _reliance_section(tree: SoftDecisionTree, data: HeldOutData,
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
    learned = feature_reliance(tree, held_out, spread)
    learned_box = feature_reliance(tree, box, spread)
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
        metrics["epic_distance_hard"] = report["epic_distance"]["hard"]
    for section, name in (("returns", "return"), ("state_rewards", "reward")):
        for key, value in report.get(section, {}).items():
            if not (section == "returns" and key == "spearman"):  # the module logs test/return_spearman
                metrics[f"{name}_{key}"] = value
    metrics["soft_hard_agreement"] = report["soft_vs_hard"]["agreement"]
    metrics["soft_hard_gap"] = report["soft_vs_hard"]["mean_gap"]
    reliance = report.get("feature_reliance", {}).get("held_out_states", {})
    for name, share in (reliance.get("learned") or {}).items():
        metrics[f"reliance_{name}"] = share
    return {f"{prefix}{key}": float(value) for key, value in metrics.items() if value is not None}


def _fmt(value: Any) -> str:
    if value is None:
        return "undefined"
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def report_markdown(report: dict[str, Any], title: str = "Alignment report") -> str:
    """A short Markdown summary of :func:`alignment_report`."""
    lines = [f"# {title}", "", f"Held-out data: {report['held_out']} ({report['num_test_trajectories']} "
             f"trajectories, {report['num_test_states']} states).", "", "| measure | soft | hard |", "|---|---|---|",
             f"| preference accuracy | {_fmt(report['pref_acc']['soft'])} | {_fmt(report['pref_acc']['hard'])} |"]
    if "epic_distance" in report:
        epic = report["epic_distance"]
        lines.append(f"| EPIC distance to the true reward (0 same, 1 opposite) | {_fmt(epic['soft'])} | "
                     f"{_fmt(epic['hard'])} |")
    lines += ["", f"Soft and hard rewards agree (soft rounded to the nearest class) on "
              f"{report['soft_vs_hard']['agreement']:.1%} of held-out states; mean gap "
              f"{report['soft_vs_hard']['mean_gap']:.3f}.", ""]
    if "returns" in report:
        lines += ["| correlation with the true reward | Pearson | Spearman | Kendall |", "|---|---|---|---|"]
        for section, label in (("returns", "held-out trajectory returns"), ("state_rewards", "per-state rewards")):
            values = report[section]
            lines.append(f"| {label} | {_fmt(values['pearson'])} | {_fmt(values['spearman'])} | "
                         f"{_fmt(values['kendall'])} |")
        lines.append("")
    if "feature_reliance" in report:
        reliance = report["feature_reliance"]
        held, box = reliance["held_out_states"], reliance["data_range"]
        lines += ["## Feature reliance", "", f"Method: {reliance['method']}.", "",
                  "| feature | learned (held-out) | true (held-out) | learned (data range) | true (data range) |",
                  "|---|---|---|---|---|"]
        for name in held["learned"]:
            row = [held["learned"][name], (held["true"] or {}).get(name, "n/a"), box["learned"][name],
                   (box["true"] or {}).get(name, "n/a")]
            lines.append(f"| {name} | " + " | ".join(_fmt(v) for v in row) + " |")
        lines += ["", *[f"- {finding}" for finding in reliance["findings"]], ""]
    return "\n".join(lines)
