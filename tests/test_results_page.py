"""The results page and the README's headline table are what the script writes from benchmarks/results.json."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from benchmarks.results_page import (
    README, README_END, README_START, RESULTS_JSON, RESULTS_PAGE, Target, against, anchor, expected_files, main,
    part_provenance, provenance, render_headlines, render_page,
)
from benchmarks.results_store import merge_section


def test_committed_page_and_readme_table_match_the_committed_json() -> None:
    # Numbers are written once: the committed page and table are exactly what the script makes of the JSON.
    for path, text in expected_files(RESULTS_JSON, RESULTS_PAGE, README).items():
        assert path.read_text(encoding="utf-8") == text, f"run `python -m benchmarks.results_page` ({path.name})"


def test_every_readme_link_names_a_heading_of_the_results_page() -> None:
    results = json.loads(RESULTS_JSON.read_text())
    headings = {anchor(line[3:]) for line in render_page(results).splitlines() if line.startswith("## ")}
    links = re.findall(r"\(docs/results\.md#([^)]+)\)", render_headlines(results))
    assert links and set(links) <= headings


def test_anchor_follows_githubs_heading_rule() -> None:
    # Lower case, punctuation dropped, each space a hyphen (so ", " leaves one hyphen, "{0, 1}" two).
    assert anchor("MNIST {0, 1}, the paper's visual domain") == "mnist-0-1-the-papers-visual-domain"
    assert anchor("Sweep workers: 2 against 1") == "sweep-workers-2-against-1"


MACHINE = {"cpu_count": 2, "processor": "x86_64", "gpu": None, "torch_version": "2.14.1",
           "load_average_at_start": [1.0, 1.0, 1.0]}


def test_parts_measured_by_separate_calls_list_each_call_in_place_of_one_command() -> None:
    first = {"command": "python -m benchmarks.readable_trees", "date": "2026-12-17", "machine": MACHINE}
    second = {"command": "python -m benchmarks.readable_trees --only b", "date": "2026-12-18", "machine": MACHINE,
              "code": {"commit": "abcdef0123456789", "uncommitted_changes": False}}
    section = {"command": "python -m benchmarks.readable_trees --only b", "date": "2026-12-18", "machine": MACHINE,
               "a": {"measured_by": first}, "c": {"measured_by": first}, "b": {"measured_by": second},
               "targets": {"x": True}}
    machine = "2 CPUs, x86_64, no GPU, torch 2.14.1, load average 1.0 at start"
    assert part_provenance(section) == [
        f"- `a, c`: measured on 2026-12-17 by `python -m benchmarks.readable_trees` ({machine})",
        f"- `b`: measured on 2026-12-18 by `python -m benchmarks.readable_trees --only b` ({machine}, commit "
        "`abcdef012345`)"]
    assert provenance(None, section)[0] == "- Commands, by part:"
    # One call for every part, or no parts at all: the section's own command, machine and date.
    for single in ({**section, "b": {"measured_by": first}}, {"command": "c", "date": "d", "machine": MACHINE}):
        assert part_provenance(single) == []
        assert provenance(None, single)[0] == f"- Command: `{single['command']}`"


def test_the_workers_page_shows_each_repeats_times_and_what_each_study_ran() -> None:
    repeat = {"one_worker_seconds": 86.2, "two_workers_seconds": 61.0, "ratio": 61.0 / 86.2,
              "one_worker_trials": {"complete": 5, "pruned": 7, "trial_seconds": 74.8},
              "two_workers_trials": {"complete": 6, "pruned": 6, "trial_seconds": 95.4}}
    page = render_page({"sweep_workers": {"command": "c", "date": "d", "machine": MACHINE, "median_ratio": 0.71,
                                          "repeats": [repeat, {"ratio": 0.56}]}})
    assert "| 0 | 86 s | 61 s | 0.71 | 5 / 6 | 75 / 95 s |" in page.splitlines()
    assert "| 1 |" not in page  # a repeat recorded before the trials were counted has no row
    assert "| 0.71 | ≤ 0.65 | **missed** |" in page


def test_the_kernel_page_shows_every_kernel_target_with_its_number() -> None:
    from benchmarks.kernel import kernel_targets  # imports torch, which the other page tests do not need

    def case(dim, depth, speedup, slowdown, diff=1e-7):
        return {"input_dim": dim, "depth": depth, "speedup_vs_reference": speedup, "slowdown_vs_mlp": slowdown,
                "max_abs_reward_diff": diff, "max_rel_node_grad_diff": 0.0, "max_rel_leaf_grad_diff": 0.0}

    cases = [case(784, 6, 8.0, 1.5), case(784, 8, 16.0, 2.5), case(784, 10, 12.0, 4.0, diff=3e-6),
             case(2, 6, 5.0, 1.0), case(2, 8, 4.6, 1.0)]
    page = render_page({"kernel": {"command": "c", "date": "d", "machine": MACHINE, "cases": cases}}).splitlines()
    # 12/16 = 0.75 < 0.9: the D=784 gap narrows; 4.6/5 = 0.92; depth 10's 4.0 is past the depth <= 8 target.
    assert "| D = 784: smallest speed-up of a depth over the one before (the gap widens) | 0.75 | ≥ 0.9 | " \
           "**missed** |" in page
    assert "| D = 2: smallest speed-up of a depth over the one before (the gap widens) | 0.92 | ≥ 0.9 | met |" in page
    # The rule's other half: D=2 ends below where it starts (4.6/5), which the benchmark's own check refuses too.
    assert "| D = 784: speed-up at the deepest depth over that at the shallowest | 1.50 | > 1 | met |" in page
    assert "| D = 2: speed-up at the deepest depth over that at the shallowest | 0.92 | > 1 | **missed** |" in page
    assert kernel_targets(cases)["gap_widens_with_depth_D2"] is False
    assert "| D = 784, depths ≤ 8: largest tree time over MLP time | 2.50 | ≤ 2 | **missed** |" in page
    assert "| largest difference from the reference (reward, relative gradients) | 3.0e-06 | ≤ 1e-05 | met |" in page


def test_the_sweep_budget_holds_the_best_trial_to_the_paper_config() -> None:
    def page(best: float) -> list[str]:
        return render_page({"sweep_budget": {"command": "c", "date": "d", "machine": MACHINE, "seconds": 148.0,
                                             "best_val_pref_acc": best, "paper_best_val_pref_acc": 0.992}}).splitlines()

    assert "| best trial's minus the paper config's | +0.008 | ≥ 0 | met |" in page(1.0)
    assert "| best trial's minus the paper config's | -0.002 | ≥ 0 | **missed** |" in page(0.99)


def test_a_section_names_the_commit_it_was_measured_on_and_whether_the_code_differed() -> None:
    section = {"command": "c", "date": "d", "machine": MACHINE, "code": {"commit": "0123456789abcdef0123",
                                                                          "uncommitted_changes": False}}
    assert provenance(None, section)[:2] == ["- Command: `c`", "- Code: commit `0123456789ab`"]
    section["code"]["uncommitted_changes"] = True
    assert provenance(None, section)[1] == ("- Code: commit `0123456789ab` with uncommitted changes to the code or "
                                            "configs")
    assert provenance(None, {**section, "code": None})[1].startswith("- Machine: ")  # an older record: no line


def test_the_machine_line_names_the_torch_thread_count() -> None:
    from benchmarks.results_page import machine_text

    assert machine_text({**MACHINE, "torch_threads": 1}) == ("2 CPUs, x86_64, no GPU, torch 2.14.1, 1 torch thread, "
                                                             "load average 1.0 at start")
    assert "2 torch threads" in machine_text({**MACHINE, "torch_threads": 2})
    # The CPU's model and torch's vector kernels, where recorded: fits differ between AVX2 and AVX-512 hosts.
    assert machine_text({**MACHINE, "cpu_model": "AMD EPYC", "cpu_capability": "AVX2"}).startswith(
        "2 CPUs, x86_64, AMD EPYC (AVX2), no GPU")


def test_against_needs_both_numbers() -> None:
    section = {"a": {"x": 0.8454, "y": 0.872}, "b": {"x": None}}
    assert against(section, ("a", "x"), ("a", "y")) == "0.845 against 0.872"
    assert against(section, ("b", "x"), ("a", "y")) is None and against(section, ("a", "x"), ("c",)) is None


def test_the_headline_table_says_met_or_missed_beside_each_target() -> None:
    results = json.loads(RESULTS_JSON.read_text())
    policy = results["policy_cartpole"]
    rows = {line.split("](")[0].lstrip("| ["): line.rstrip(" |").rsplit("| ", 1)[1]
            for line in render_headlines(results).splitlines()[2:]}
    hard = rows["CartPole side start: hard-reward policy over the true-reward one"]
    assert hard == ("met" if policy["targets"]["side_hard_iqm_le_0.3_true"] else "**missed**")


@pytest.fixture
def copies(tmp_path):
    """Copies of the committed JSON, page and README, in a temporary folder."""
    paths = {"results": tmp_path / "results.json", "page": tmp_path / "results.md", "readme": tmp_path / "README.md"}
    for source, key in ((RESULTS_JSON, "results"), (RESULTS_PAGE, "page"), (README, "readme")):
        shutil.copy(source, paths[key])
    return paths


def _args(paths: dict, *extra: str) -> list[str]:
    return ["--results", str(paths["results"]), "--page", str(paths["page"]), "--readme", str(paths["readme"]),
            *extra]


def test_check_fails_when_the_json_changes_and_passes_after_a_rewrite(copies) -> None:
    assert main(_args(copies, "--check")) == 0
    merge_section(copies["results"], "sweep_workers", {"median_ratio": 0.9})
    # The committed files no longer match the JSON.
    assert main(_args(copies, "--check")) == 1
    assert main(_args(copies)) == 0
    assert main(_args(copies, "--check")) == 0
    # The new value reached both files, and a ratio of 0.9 misses the <= 0.65 target on the page.
    assert "| 0.90 | ≤ 0.65 |" in copies["readme"].read_text()
    assert "| 0.90 | ≤ 0.65 | **missed** |" in copies["page"].read_text()


def test_rewrite_touches_only_the_readme_between_its_markers(copies) -> None:
    before = copies["readme"].read_text()
    merge_section(copies["results"], "cartpole_fit", {"metrics": {"test/pref_acc": 0.5}})
    main(_args(copies))
    after = copies["readme"].read_text()
    head, tail = before.split(README_START)[0], before.split(README_END)[1]
    assert after.startswith(head + README_START) and after.endswith(README_END + tail)
    assert "| 0.500 | ≥ 0.95 |" in after


def test_readme_without_markers_fails_in_one_line(copies, capsys) -> None:
    copies["readme"].write_text("# no table here\n")
    assert main(_args(copies)) == 2
    assert capsys.readouterr().err == (f"error: README.md must hold {README_START} followed by {README_END} but they "
                                       "were not found.\n")


def test_missing_values_read_not_measured_and_unknown_sections_are_shown() -> None:
    page = render_page({"cartpole_fit": {"metrics": {"test/pref_acc": 0.97}},
                        "new_benchmark": {"command": "python -m benchmarks.new", "speed": {"pairs_per_s": 1234.5}}})
    assert "| held-out preference accuracy `test/pref_acc` | 0.970 | ≥ 0.95 | met |" in page
    assert "| process start to the end of fit | not measured | < 60 s |  |" in page
    # A value that is not a number is no measure either: it reads as not measured (formatting it would fail).
    odd = render_page({"cartpole_fit": {"metrics": {"test/pref_acc": "n/a"}}})
    assert "| held-out preference accuracy `test/pref_acc` | not measured | ≥ 0.95 |  |" in odd
    # A section the script has no view for is still rendered, as a flat table of its values.
    assert "## new_benchmark" in page and "| `speed.pairs_per_s` | 1.23e+03 |" in page
    assert "- Command: `python -m benchmarks.new`" in page


def test_target_compares_with_its_operator() -> None:
    assert Target(">=", 0.95).met(0.95) and not Target(">=", 0.95).met(0.949)
    assert Target("<", 0.3).met(0.29) and not Target("<", 0.3).met(0.3)
    assert str(Target(">=", 3.0, "×")) == "≥ 3×"


def test_merge_section_replaces_its_own_section_and_keeps_the_others(tmp_path) -> None:
    path = tmp_path / "results.json"
    merge_section(path, "a", {"x": 1})  # creates the file
    merge_section(path, "b", {"y": 2})
    merge_section(path, "a", {"x": 3})
    assert json.loads(path.read_text()) == {"a": {"x": 3}, "b": {"y": 2}}


def test_a_measure_held_as_null_reads_differently_from_a_missing_one() -> None:
    page = render_page({"cartpole_fit": {"seconds_to_val_pref_acc_0.95": None, "epochs": 3}})
    # The benchmark ran and val/pref_acc never reached 0.95: that is not the same as never measuring it.
    assert "| process start to the first epoch with val/pref_acc ≥ 0.95 | not reached |  |  |" in page
    assert "| training pairs/s over the fit's epochs, validation included | not measured |  |  |" in page


def test_the_cartpole_section_shows_the_recorded_runs_tree() -> None:
    tree = "# Reward tree: depth 1\nnode 0: if 1.00·pole_angle > 0 go left (leaf 0), else right (leaf 1)\n"
    page = render_page({"cartpole_fit": {"command": "c", "date": "d", "machine": MACHINE, "tree_txt": tree}})
    assert "```\n# Reward tree: depth 1\nnode 0: if 1.00·pole_angle > 0 go left (leaf 0), else right (leaf 1)\n```" \
        in page
    assert "![The recorded CartPole reward tree](cartpole-tree.png)" in page
    # A record made before the tree was kept shows no empty block.
    assert "```" not in render_page({"cartpole_fit": {"command": "c", "date": "d", "machine": MACHINE}})
