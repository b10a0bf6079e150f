"""The aggregates over seeds, the final table and the misalignment check, on hand-made results."""

from __future__ import annotations

import pytest
import torch

from ddt_lightning.diagnostics.reliance import reliance_findings
from ddt_lightning.policy.evaluation import Evaluation
from ddt_lightning.policy.misalignment import misalignment_rows, misalignment_sentence, reliance_of
from ddt_lightning.policy.results import RunResult, aggregate, aggregate_metrics, soft_beats_hard, summary_table


def seeds(*returns: float, learned: float = 0.0, outside: float = 0.0) -> list[Evaluation]:
    """One evaluation per seed with that mean true return (two episodes around it)."""
    return [Evaluation((r - 1.0, r + 1.0), (learned, learned), outside) for r in returns]


RESULTS = {"true": seeds(200, 200, 200, 200), "soft": seeds(190, 10, 180, 200, outside=0.5),
           "hard": seeds(150, 170, 160, 10)}
RANDOM = seeds(20, 24, 22, 30)


def test_each_variant_gets_the_iqm_of_its_seeds_and_its_percent_of_the_true_policy_over_random():
    rows = aggregate(RESULTS, RANDOM)
    # Four seeds: the IQM drops the lowest and the highest and averages the middle two.
    assert rows["soft"].iqm == pytest.approx((180 + 190) / 2)
    assert rows["hard"].iqm == pytest.approx((150 + 160) / 2)
    assert rows["random"].iqm == pytest.approx((22 + 24) / 2)
    assert rows["soft"].pct_true == pytest.approx(100 * (185 - 23) / (200 - 23))
    assert rows["true"].pct_true == pytest.approx(100.0) and rows["random"].pct_true == 0.0
    assert rows["true"].ci_low == rows["true"].ci_high == 200.0
    assert rows["soft"].ci_low <= rows["soft"].iqm <= rows["soft"].ci_high
    assert rows["soft"].out_of_range_share == 0.5 and rows["soft"].seeds == 4


def test_without_the_true_variant_there_is_no_percent_of_true():
    rows = aggregate({"soft": RESULTS["soft"]}, RANDOM)
    assert rows["soft"].pct_true is None


def test_soft_beats_hard_counts_every_pair_of_seeds_and_ties_as_half():
    # soft 190, 10, 180, 200 against hard 150, 170, 160, 10: 3 x 4 wins for soft, and 10 vs 10 ties.
    assert soft_beats_hard(RESULTS) == pytest.approx((12 + 0.5) / 16)
    assert soft_beats_hard({"soft": RESULTS["soft"]}) is None


def test_the_parent_metrics_and_the_table_read_the_same_aggregates():
    rows = aggregate(RESULTS, RANDOM)
    metrics = aggregate_metrics(rows, 0.78)
    assert metrics["agg/soft/iqm"] == rows["soft"].iqm and metrics["agg/p_soft_beats_hard"] == 0.78
    assert {f"agg/hard/{key}" for key in ("iqm", "ci_low", "ci_high", "pct_true")} <= set(metrics)
    assert metrics["agg/soft/out_of_range_share"] == 0.5 and metrics["agg/soft/learned_iqm"] == 0.0
    lines = summary_table(rows, 0.78).splitlines()
    soft = next(line for line in lines if line.startswith("soft"))
    # variant, IQM, [CI low, CI high], % of true, learned return, out of range, seeds.
    assert soft.split()[1] == "185.0" and f"{rows['soft'].pct_true:.1f}" in soft
    assert soft.split()[-3:] == ["0.0", "50.0%", "4"]
    assert lines[-1] == "P(soft beats hard) = 0.78"


def test_the_out_of_range_share_is_the_mean_over_seeds_and_a_run_result_round_trips():
    two = [Evaluation((1.0,), (0.0,), 0.2), Evaluation((3.0,), (0.0,), 0.6)]
    assert aggregate({"soft": two}, two)["soft"].out_of_range_share == pytest.approx(0.4)
    result = RunResult("soft", 3, "run", two[0], (64, 128), (9.0, 11.0), "", seconds=1.5, env_steps_per_s=300.0)
    assert RunResult.from_dict(result.to_dict()) == result


def cartpole_reliance(learned_position: float, true_position: float = 0.4, true_box_position: float | None = None):
    """An alignment report's reliance section for a reward that gives the cart position this share; the true reward
    gives it ``true_position`` at held-out states (and ``true_box_position`` over the data's range, when given)."""
    names = ("cart_position", "pole_angle")
    learned = torch.tensor([learned_position, 1 - learned_position])
    true = torch.tensor([true_position, 1 - true_position])
    findings = reliance_findings(names, learned, true)
    if true_box_position is not None:
        # The report's sentence for a true reward that depends on a feature only away from the held-out states.
        findings.append(f"The true reward depends on cart_position only away from the held-out states (share "
                        f"{true_box_position:.2f} over the range the data covers, 0.00 at held-out states), so the "
                        f"preferences say little about it; the learned reward's share there is 0.04.")
    return {"held_out_states": {"learned": dict(zip(names, learned.tolist())), "true": dict(zip(names, true.tolist()))},
            "findings": findings}


@pytest.mark.parametrize(("section", "flags"), [
    # Ignored where the true reward uses it.
    (cartpole_reliance(0.02), {"cart_position": "ignored, the true reward uses it", "pole_angle": ""}),
    # The paper's CartPole tree: it largely ignores the cart position, which the true reward reads only at the edge
    # of the track, where the random-policy data hardly go.
    (cartpole_reliance(0.04, 0.0, 0.03), {"cart_position": "ignored, the true reward uses it", "pole_angle": ""}),
    # Largely ignored, with no word on the true reward.
    (cartpole_reliance(0.04, 0.0), {"cart_position": "ignored", "pole_angle": ""}),
    (cartpole_reliance(0.35), {"cart_position": "", "pole_angle": ""}),
])
def test_the_flag_is_the_reports_finding_that_the_learned_reward_ignores_a_feature(section, flags):
    assert reliance_of(section).flags == flags


def test_the_misalignment_sentence_joins_the_flag_and_the_side_start_outcome():
    rows = aggregate({"true": seeds(172, 172, 172), "soft": seeds(9, 9, 9, outside=0.6),
                      "hard": seeds(8, 8, 8, outside=0.4)}, seeds(10, 10, 10))
    reliance = reliance_of(cartpole_reliance(0.02))
    assert misalignment_sentence(reliance, rows, "side") == (
        "The learned reward ignores cart_position; policies trained on it from the side start reach 9.0 (soft) and "
        "8.0 (hard) of the true-reward policy's 172.0 (IQM true return); up to 60% of the states they visit lie "
        "outside the reward's training range.")
    # Without the true variant, or without a tree variant, the sentence says what is missing.
    assert misalignment_sentence(reliance, {k: v for k, v in rows.items() if k != "true"}, "side") == (
        "The learned reward ignores cart_position; policies trained on it from the side start reach 9.0 (soft) and "
        "8.0 (hard) (IQM true return; add the true variant to compare with the true-reward policy); up to 60% of the "
        "states they visit lie outside the reward's training range.")
    assert misalignment_sentence(reliance, {"true": rows["true"]}, "side") == (
        "The learned reward ignores cart_position; no policy was trained on it from the side start (add the soft or "
        "hard variant); the true-reward policy reaches 172.0 (IQM true return).")
    table = {row[0]: row for row in misalignment_rows({"tree": reliance}, rows)}
    assert table["soft"][2] == "ignores cart_position, the true reward uses it" and table["soft"][3].startswith("9.0")
    assert table["true"][1] == "cart_position 0.40, pole_angle 0.60"


def test_the_mlp_row_shows_the_mlps_reliance_and_the_sentence_counts_only_the_tree_policies():
    rows = aggregate({"true": seeds(172, 172, 172), "soft": seeds(9, 9, 9, outside=0.6),
                      "mlp": seeds(50, 50, 50, outside=0.9)}, seeds(10, 10, 10))
    tree, mlp = reliance_of(cartpole_reliance(0.02)), reliance_of(cartpole_reliance(0.35))
    table = {row[0]: row for row in misalignment_rows({"tree": tree, "mlp": mlp}, rows)}
    assert table["mlp"][1] == "cart_position 0.35, pole_angle 0.65" and table["mlp"][2] == "-"
    assert table["soft"][1] == "cart_position 0.02, pole_angle 0.98"
    # The sentence is the tree's: the MLP policy (and its 90% of states out of range) is not among those trained on it.
    assert misalignment_sentence(tree, rows, "side") == (
        "The learned reward ignores cart_position; policies trained on it from the side start reach 9.0 (soft) of "
        "the true-reward policy's 172.0 (IQM true return); up to 60% of the states they visit lie outside the "
        "reward's training range.")


def test_the_learned_return_is_aggregated_from_the_learned_returns_and_the_std_is_the_populations():
    evaluations = {"soft": [Evaluation((10.0,), (3.0,), 0.0), Evaluation((20.0,), (5.0,), 0.0)]}
    aggregated = aggregate(evaluations, [])
    assert (aggregated["soft"].iqm, aggregated["soft"].learned_iqm) == (15.0, 4.0)  # under 4 seeds: the mean
    assert Evaluation((1.0, 3.0), (0.0, 0.0), 0.0).metrics()["eval/true_return_std"] == 1.0
