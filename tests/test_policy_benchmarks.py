"""The policy benchmarks' bookkeeping: what a call's results become in the section, and the targets it meets."""

from __future__ import annotations

from benchmarks.policy_cartpole import call_summary, targets


def row(iqm: float) -> dict:
    return {"iqm": iqm, "ci_low": iqm - 1, "ci_high": iqm + 1, "pct_true": None}


def test_a_call_summary_keeps_each_variants_per_seed_means_in_seed_order():
    results = {"parent_run_id": "p", "aggregates": {"soft": row(190)}, "p_soft_beats_hard": 0.5,
               "runs": [{"variant": "soft", "seed": 0, "eval": {"true_return_mean": 180.0}},
                        {"variant": "hard", "seed": 0, "eval": {"true_return_mean": 150.0}},
                        {"variant": "soft", "seed": 1, "eval": {"true_return_mean": 200.0}}],
               "random": [{"true_return_mean": 20.0}, {"true_return_mean": 22.0}]}
    summary = call_summary(results, 12.5, "python -m ddt_lightning policy ...")
    assert summary["per_seed_true_return"] == {"soft": [180.0, 200.0], "hard": [150.0]}
    assert summary["random_per_seed_true_return"] == [20.0, 22.0]
    assert (summary["seconds"], summary["parent_run_id"]) == (12.5, "p") and "misalignment" not in summary


def test_the_targets_follow_the_issue_and_unmeasured_ones_are_none():
    section = {"standard": {"seconds": 1700.0, "aggregates": {"soft": row(191), "hard": row(189)}},
               "side": {"aggregates": {"true": row(172), "soft": row(51), "hard": row(52)}},
               "overhead": {"ratio_to_true_median": {"soft": 0.9, "hard": 0.8}}}
    assert targets(section) == {
        "standard_soft_iqm_ge_190": True, "standard_hard_iqm_ge_190": False, "side_true_iqm_ge_150": True,
        # 0.3 x 172 = 51.6
        "side_soft_iqm_le_0.3_true": True, "side_hard_iqm_le_0.3_true": False, "standard_call_lt_30_min": True,
        "overhead_soft_ge_0.85": True, "overhead_hard_ge_0.85": False}
    assert set(targets({}).values()) == {None}
