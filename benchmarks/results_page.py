"""Render ``benchmarks/results.json`` as ``docs/results.md`` and as the README's headline table.

    python -m benchmarks.results_page            # rewrite docs/results.md and the table in README.md
    python -m benchmarks.results_page --check    # exit 1 when either committed file differs from the JSON

Each measured number lives once, in ``results.json``, in the section its benchmark wrote. This module holds
how each known section is shown (labels, formats, the targets the project holds itself to); a section it does
not know is still shown, as a flat table of its values. The README's table sits between ``README_START`` and
``README_END`` and links every row to its section of the results page.
"""

from __future__ import annotations

import argparse
import json
import math
import operator
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ddt_lightning.checks import is_number

ROOT = Path(__file__).resolve().parent.parent
RESULTS_JSON = ROOT / "benchmarks" / "results.json"
RESULTS_PAGE = ROOT / "docs" / "results.md"
README = ROOT / "README.md"
README_START = "<!-- results:start -->"
README_END = "<!-- results:end -->"
NOT_MEASURED = "not measured"

KeyPath = tuple[str, ...]
_OPERATORS = {">=": operator.ge, ">": operator.gt, "<=": operator.le, "<": operator.lt}
_SIGNS = {">=": "≥", ">": ">", "<=": "≤", "<": "<"}


@dataclass(frozen=True)
class Target:
    """A level the project holds a measure to: ``value op threshold`` (``op`` one of ``>=``, ``>``, ``<=``, ``<``)."""

    op: str
    threshold: float
    unit: str = ""

    def met(self, value: float) -> bool:
        """Whether ``value`` reaches the target."""
        return bool(_OPERATORS[self.op](value, self.threshold))

    def __str__(self) -> str:
        return f"{_SIGNS[self.op]} {self.threshold:g}{self.unit}"


@dataclass(frozen=True)
class Row:
    """One measure of a section: where its number is, how to print it, its target and an optional detail.

    ``path`` walks nested keys of the section, or is a function computing the number from it; ``fmt`` formats
    the number; ``detail`` returns text shown after it (for example the parts a ratio was made of), or ``None``.
    ``when_null`` is shown when the section holds the key with the value ``null`` (measured, but there is no
    number); a missing key reads "not measured".
    """

    key: str
    label: str
    path: KeyPath | Callable[[dict[str, Any]], Any]
    fmt: str = "{:.3f}"
    target: Target | None = None
    detail: Callable[[dict[str, Any]], str | None] | None = None
    when_null: str = "none"


@dataclass(frozen=True)
class View:
    """How a section of ``results.json`` is shown: title, what it measures, the command that reruns it, rows."""

    name: str
    title: str
    about: str
    rerun: str
    rows: Sequence[Row] = ()
    tables: Callable[[dict[str, Any]], list[str]] | None = None


def lookup(section: dict[str, Any], path: KeyPath) -> Any:
    """The value at ``path`` in ``section``, or ``None`` when any key on the way is missing."""
    value: Any = section
    for key in path:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def _readable_trees_tables(section: dict[str, Any]) -> list[str]:
    return ["![MNIST depth 4: which digits each node sends left, and each leaf's digit mix](mnist-routing-table.png)", "",
            "With the balance penalty (0.01):", "",
            "![MNIST depth 4 with the balance penalty: which digits each node sends left, and each leaf's digit mix]"
            "(mnist-balanced-routing-table.png)"]


def _cartpole_tree(section: dict[str, Any]) -> list[str]:
    """The recorded run's ``tree.txt`` and tree figure (``benchmarks.cartpole_paper`` keeps both)."""
    text = section.get("tree_txt")
    if not isinstance(text, str):
        return []
    return ["The best checkpoint's rules, as `explain` wrote them to `tree.txt`:", "",
            "```", *text.rstrip().splitlines(), "```", "", "![The recorded CartPole reward tree](cartpole-tree.png)"]


def against(section: dict[str, Any], first: KeyPath, second: KeyPath) -> str | None:
    """``"<first> against <second>"`` (3 decimals) when ``section`` holds both numbers, else ``None``."""
    values = lookup(section, first), lookup(section, second)
    return f"{values[0]:.3f} against {values[1]:.3f}" if all(is_number(value) for value in values) else None


def part_provenance(section: dict[str, Any]) -> list[str]:
    """One line per call that measured some of a section's parts (their ``measured_by``), when there were several;
    the page then gives these in place of the section's one command and date."""
    calls: dict[tuple[str, str], tuple[list[str], Any]] = {}
    for part, value in section.items():
        if isinstance(value, dict) and isinstance(value.get("measured_by"), dict):
            by = value["measured_by"]
            calls.setdefault((by["command"], by["date"]), ([], by))[0].append(part)
    if len(calls) < 2:
        return []
    return [f"- `{', '.join(parts)}`: measured on {date} by `{command}` ({machine_text(by.get('machine'))}"
            f"{_commit_note(by.get('code'))})" for (command, date), (parts, by) in calls.items()]


def learned_beta(section: dict[str, Any]) -> str | None:
    """The beta that the learned-beta MNIST tree of ``readable_trees`` ends with, as its ``tree.txt`` header says."""
    found = re.search(r"beta = ([0-9.]+)", lookup(section, ("mnist_balanced_learned_beta", "tree_txt")) or "")
    return found.group(1) if found else None


def _cell(value: Any, fmt: str = "{:.3g}") -> str:
    if value is None:
        return "–"
    if is_number(value):
        return fmt.format(value)
    if isinstance(value, (list, dict)):
        return "`" + json.dumps(value) + "`"
    return str(value).replace("|", "\\|")


def table(headers: Sequence[str], rows: Sequence[Sequence[str]], align: str | None = None) -> list[str]:
    """A Markdown table; ``align`` gives one character per column, ``l`` or ``r`` (default: first left, rest right)."""
    align = align or "l" + "r" * (len(headers) - 1)
    rule = ["---" if a == "l" else "---:" for a in align]
    return ["| " + " | ".join(cells) + " |" for cells in (headers, rule, *rows)]


# --- what each section shows ------------------------------------------------------------------------------


def _reliance_detail(section: dict[str, Any]) -> str | None:
    metrics = section.get("metrics") or {}
    angle, position = metrics.get("test/reliance_pole_angle"), metrics.get("test/reliance_cart_position")
    if not (is_number(angle) and is_number(position)):
        return None
    return f"pole_angle {angle:.3f} : cart_position {position:.3f}"


def _epoch_detail(key: str) -> Callable[[dict[str, Any]], str | None]:
    def detail(section: dict[str, Any]) -> str | None:
        epochs = section.get(key)
        return f"{epochs} epochs" if is_number(epochs) else None
    return detail


def _digits_detail(section: dict[str, Any]) -> str | None:
    by_digit = section.get("digit_acc_hard_by_digit") or {}
    images = section.get("test_images")
    parts = [f"{digit}s {value:.4f}" for digit, value in by_digit.items() if is_number(value)]
    if is_number(images):
        parts.insert(0, f"{images:,} images")
    return ", ".join(parts) or None


def _kernel_tables(section: dict[str, Any]) -> list[str]:
    cases = section.get("cases") or []
    dims = sorted({c["input_dim"] for c in cases})
    depths = sorted({c["depth"] for c in cases})
    by_case = {(c["input_dim"], c["depth"]): c for c in cases}
    headers = ["depth"]
    for dim in dims:
        headers += [f"D={dim} tree/reference speed-up", f"D={dim} tree time/MLP time"]
    rows = []
    for depth in depths:
        row = [str(depth)]
        for dim in dims:
            case = by_case.get((dim, depth), {})
            row += [_cell(case.get("speedup_vs_reference"), "{:.2f}×"), _cell(case.get("slowdown_vs_mlp"), "{:.2f}")]
        rows.append(row)
    lines = ["Forward + backward on 4,096 states, side by side in one process:", ""] if cases else []
    lines += table(headers, rows) if rows else []
    study = section.get("thread_study") or []
    if study:
        lines += ["", "Depth 6, milliseconds per forward + backward by intra-op threads:", ""]
        threads = sorted({n for s in study for n in s["median_s_by_threads"]}, key=int)
        lines += table(["input D", *(f"{n} thread(s)" for n in threads)],
                       [[str(s["input_dim"]), *(_cell(1e3 * s["median_s_by_threads"][n], "{:.2f}")
                                                if n in s["median_s_by_threads"] else "–" for n in threads)]
                        for s in study])
    return lines


def _kernel_series(section: dict[str, Any], dim: int, key: str, max_depth: int = 99) -> list[float]:
    cases = sorted((c for c in section.get("cases") or []
                    if c.get("input_dim") == dim and c.get("depth", 0) <= max_depth), key=lambda c: c["depth"])
    return [c[key] for c in cases if is_number(c.get(key))]


def _smallest_step(section: dict[str, Any], dim: int) -> float | None:
    """The smallest ratio of a depth's speed-up over the reference to the next shallower depth's (the benchmark's
    widening rule: each at least 0.9)."""
    series = _kernel_series(section, dim, "speedup_vs_reference")
    return min(b / a for a, b in zip(series, series[1:])) if len(series) >= 2 else None


def _overall_widening(section: dict[str, Any], dim: int) -> float | None:
    """The deepest depth's speed-up over the reference against the shallowest's (the widening rule's second half:
    above 1)."""
    series = _kernel_series(section, dim, "speedup_vs_reference")
    return series[-1] / series[0] if len(series) >= 2 else None


def _largest_mlp_slowdown(section: dict[str, Any]) -> float | None:
    series = _kernel_series(section, 784, "slowdown_vs_mlp", max_depth=8)
    return max(series) if series else None


def _largest_reference_difference(section: dict[str, Any]) -> float | None:
    keys = ("max_abs_reward_diff", "max_rel_node_grad_diff", "max_rel_leaf_grad_diff")
    values = [c[key] for c in section.get("cases") or [] for key in keys if is_number(c.get(key))]
    return max(values) if values else None


def _kernel_case(section: dict[str, Any], dim: int, depth: int, key: str) -> float | None:
    for case in section.get("cases") or []:
        if case.get("input_dim") == dim and case.get("depth") == depth:
            return case.get(key)
    return None


def _scaling_tables(section: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for key, label in (("by_pairs", "pairs"), ("by_depth", "depth")):
        entries = section.get(key) or []
        if entries:
            lines += ["", *table([label, "seconds per training epoch"],
                                 [[str(e[label]), _cell(e.get("epoch_seconds"), "{:.3f}")] for e in entries])]
    return lines[1:]


def _memory_modes_table(section: dict[str, Any]) -> list[str]:
    modes = section.get("modes") or {}
    if not modes:
        return []
    target = Target("<", 100.0, " MB")
    rows = []
    for mode, result in modes.items():
        beyond = result.get("rss_added_beyond_images_mb")
        rows.append([mode, _cell(result.get("train_pairs"), "{:,}"), _cell(result.get("image_tensor_mb"), "{:.1f} MB"),
                     _cell(beyond, "+{:.1f} MB"), str(target), _status(beyond, target)])
    return table(["trajectories", "training pairs", "image tensor", "resident memory beyond it", "target", ""], rows,
                 "lrrrrl")


def _best_over_paper(section: dict[str, Any]) -> float | None:
    best, paper = section.get("best_val_pref_acc"), section.get("paper_best_val_pref_acc")
    return best - paper if is_number(best) and is_number(paper) else None


def _workers_repeats_table(section: dict[str, Any]) -> list[str]:
    rows = []
    for number, repeat in enumerate(section.get("repeats") or []):
        one, two = repeat.get("one_worker_trials") or {}, repeat.get("two_workers_trials") or {}
        if not one or not two:
            continue  # a record from before the trials were counted
        rows.append([str(number), _cell(repeat.get("one_worker_seconds"), "{:.0f} s"),
                     _cell(repeat.get("two_workers_seconds"), "{:.0f} s"), _cell(repeat.get("ratio"), "{:.2f}"),
                     f"{one.get('complete')} / {two.get('complete')}",
                     f"{_cell(one.get('trial_seconds'), '{:.0f}')} / {_cell(two.get('trial_seconds'), '{:.0f} s')}"])
    if not rows:
        return []
    return table(["repeat", "1 worker", "2 workers", "ratio", "complete trials (1 / 2 workers)",
                  "summed trial time (1 / 2 workers)"], rows, "lrrrrr")


def _pareto_front_table(section: dict[str, Any]) -> list[str]:
    rows = [[str(row.get("trial")), _cell(row.get("effective_nodes"), "{:.0f}"), _cell(row.get("val/pref_acc")),
             _cell(row.get("epic_distance")), _cell(row.get("run_id"))] for row in section.get("front") or []]
    if not rows:
        return []
    return table(["front trial", "effective nodes", "val/pref_acc", "EPIC", "child run"], rows, "lrrrl")


def _training_rows(config: str, label: str) -> list[Row]:
    return [
        Row(f"{config}_pairs_per_s", f"{label}: steady-state training pairs/s", (config, "pairs_per_s"), "{:,.0f}"),
        Row(f"{config}_batch1", f"{label}: batch-size-1 plain loop, pairs/s", (config, "batch1_pairs_per_s"),
            "{:,.0f}"),
        Row(f"{config}_ratio", f"{label}: ratio to batch size 1 (reported, not a target)",
            (config, "speedup_vs_batch1"), "{:.1f}×"),
        Row(f"{config}_seconds_to_095", f"{label}: seconds of training to val/pref_acc ≥ 0.95",
            (config, "seconds_to_val_acc_0.95"), "{:.2f} s", detail=lambda s, c=config: _epoch_detail(
                "epochs_to_val_acc_0.95")(s.get(c) or {}), when_null="not reached"),
        Row(f"{config}_data_share", f"{label}: data path share of a step", (config, "data_fraction_of_step"),
            "{:.1%}"),
    ]


def _aggregate(call: str, variant: str, key: str = "iqm") -> Callable[[dict[str, Any]], Any]:
    """A policy call's aggregate of one variant (``iqm``, ``ci_low``, ``ci_high``, ``pct_true``)."""
    def value(section: dict[str, Any]) -> Any:
        return lookup(section, (call, "aggregates", variant, key))
    return value


def _ci_detail(call: str, variant: str) -> Callable[[dict[str, Any]], str | None]:
    def detail(section: dict[str, Any]) -> str | None:
        low, high = _aggregate(call, variant, "ci_low")(section), _aggregate(call, variant, "ci_high")(section)
        seeds = lookup(section, (call, "per_seed_true_return", variant))
        if not (is_number(low) and is_number(high)):
            return None
        text = f"95% CI [{low:.1f}, {high:.1f}]"
        if isinstance(seeds, list) and seeds:
            text += f" over {len(seeds)} seeds: " + " / ".join(f"{value:.1f}" for value in seeds)
        return text
    return detail


def _over_side_true(variant: str) -> Callable[[dict[str, Any]], Any]:
    """A side-start variant's IQM over the true-reward policy's."""
    def value(section: dict[str, Any]) -> Any:
        learned, true = _aggregate("side", variant)(section), _aggregate("side", "true")(section)
        return learned / true if is_number(learned) and is_number(true) and true > 0 else None
    return value


def _random_floor(call: str) -> Callable[[dict[str, Any]], Any]:
    def value(section: dict[str, Any]) -> Any:
        floor = lookup(section, (call, "random_per_seed_true_return"))
        return sum(floor) / len(floor) if isinstance(floor, list) and floor else None
    return value


def _misalignment_detail(section: dict[str, Any]) -> str | None:
    misalignment = lookup(section, ("side", "misalignment"))
    sentence = misalignment.get("sentence") if isinstance(misalignment, dict) else None
    return sentence if isinstance(sentence, str) else None


def _policy_rows() -> tuple[Row, ...]:
    rows = []
    for variant, target in (("soft", Target(">=", 190.0)), ("hard", Target(">=", 190.0)), ("mlp", None),
                            ("true", None)):
        rows.append(Row(f"standard_{variant}", f"standard start, `{variant}` reward: IQM of the true return",
                        _aggregate("standard", variant), "{:.1f}", target, _ci_detail("standard", variant)))
    rows.append(Row("standard_random", "standard start, random policy: mean true return", _random_floor("standard"),
                    "{:.1f}"))
    rows.append(Row("standard_seconds", "standard-start call (4 variants × 5 seeds, 2 workers), wall time",
                    ("standard", "seconds"), "{:.0f} s", Target("<", 1800.0, " s")))
    rows.append(Row("side_true", "side start, `true` reward: IQM of the true return", _aggregate("side", "true"),
                    "{:.1f}", Target(">=", 150.0), _ci_detail("side", "true")))
    for variant in ("soft", "hard"):
        rows.append(Row(f"side_{variant}", f"side start, `{variant}` reward: IQM of the true return",
                        _aggregate("side", variant), "{:.1f}", detail=_ci_detail("side", variant)))
        rows.append(Row(f"side_{variant}_over_true", f"side start, `{variant}` IQM over the `true` IQM",
                        _over_side_true(variant), "{:.2f}", Target("<=", 0.3),
                        _misalignment_detail if variant == "soft" else None))
    for variant in ("soft", "hard"):
        rows.append(Row(f"overhead_{variant}", f"PPO env steps/s with the `{variant}` wrapper over the true reward",
                        ("overhead", "ratio_to_true_median", variant), "{:.2f}", Target(">=", 0.85)))
    return tuple(rows)


ONLINE_RULES = ("random", "uncertainty", "disagreement", "uncertainty_discount_ties", "disagreement_discount_ties")


def _labels_needed_detail(rule: str) -> Callable[[dict[str, Any]], str | None]:
    def detail(section: dict[str, Any]) -> str | None:
        runs = lookup(section, ("runs", rule))
        if not isinstance(runs, dict) or not runs:
            return None
        return "seeds: " + " / ".join(str(run.get("labels_needed") or "–") for run in runs.values())
    return detail


def _labels_to(rule: str, accuracy: float) -> Callable[[dict[str, Any]], Any]:
    """The median over seeds of the labels of the first round at ``accuracy`` or more, from the recorded curves
    (``None`` when a seed never got there within its curve)."""
    def value(section: dict[str, Any]) -> Any:
        runs = lookup(section, ("runs", rule))
        if not isinstance(runs, dict) or not runs:
            return None
        needed = [next((labels for labels, acc, _ in run["curve"] if acc >= accuracy), math.inf)
                  for run in runs.values()]
        median = sorted(needed)[len(needed) // 2]
        return None if math.isinf(median) else median
    return value


def _label_efficiency_rows(fine: bool) -> tuple[Row, ...]:
    rows = [Row(rule, _rule_label(rule), ("median_labels_needed", rule), "{:,.0f}",
                detail=_labels_needed_detail(rule)) for rule in ONLINE_RULES]
    # A stricter level, from the same curves: where the rules part ways above 0.95 (reported, not a target).
    # A run stops once it reaches 0.95 and has gone as far as the curve's labels (benchmarks/online.py: 500, and 100
    # for the fine runs), so "not reached" is within those.
    curve = 100 if fine else 500
    rows += [Row(f"{rule}_099", _rule_label(rule).replace("0.95", "0.99"), _labels_to(rule, 0.99), "{:,.0f}",
                 when_null=f"not reached (a run stops at {curve} labels once at 0.95)") for rule in ONLINE_RULES]
    if not fine:
        rows.append(Row("best_over_random", "the best rule's median over `random`'s", ("best_over_random",), "{:.2f}",
                        Target("<=", 0.8), _best_rule_detail))
    return tuple(rows)


def _best_rule_detail(section: dict[str, Any]) -> str | None:
    medians = section.get("median_labels_needed")
    if isinstance(medians, dict) and len(set(medians.values())) == 1:
        return f"every rule needs {next(iter(medians.values())):,.0f}: the first round"
    return f"best: {section.get('best_rule')}"


def _rule_label(rule: str) -> str:
    """A rule's row label, its name in code type."""
    name = f"`{rule.removesuffix('_discount_ties')}`" + (" discounting ties" if rule.endswith("_ties") else "")
    return f"{name}: median labels to held-out pref_acc ≥ 0.95"


def _figure(section: dict[str, Any]) -> list[str]:
    figure = section.get("figure")
    if not isinstance(figure, str):
        return []
    return [f"![median held-out pref_acc against labels, one line per rule]({Path(figure).name})"]


def _mnist_online_tables(section: dict[str, Any]) -> list[str]:
    medians = section.get("median_pref_acc")
    budgets = section.get("budgets") or []
    if not isinstance(medians, dict):
        return []
    rows = [[f"`{rule}`", *(_cell(lookup(medians, (rule, str(b))), "{:.3f}") for b in budgets)]
            for rule in medians]
    return ["Median held-out pref_acc over the seeds, by labels:", "",
            *table(["rule", *(f"{b:,} labels" for b in budgets)], rows, "l" + "r" * len(budgets))]


def _ensemble_tables(section: dict[str, Any]) -> list[str]:
    cases = section.get("cases")
    if not isinstance(cases, dict):
        return []
    rows = [[f"{int(labels):,}", _cell(case.get("one_tree_seconds"), "{:.2f} s"),
             _cell(case.get("five_trees_seconds"), "{:.2f} s"), _cell(case.get("five_over_one"), "{:.2f}×"),
             _cell(case.get("six_trees_seconds"), "{:.2f} s"), _cell(case.get("six_over_one"), "{:.2f}×")]
            for labels, case in cases.items()]
    return table(["labels", "1 tree", "5 trees", "5 over 1", "6 trees", "6 over 1"], rows, "rrrrrr")


def _online_ppo_tables(section: dict[str, Any]) -> list[str]:
    calls = section.get("calls")
    if not isinstance(calls, dict):
        return []
    rows = [[seed, str(call.get("labels")), _cell(call.get("final_true_return"), "{:.1f}"),
             _cell(call.get("seconds"), "{:.0f} s")] for seed, call in calls.items()]
    return table(["seed", "labels", "final true return", "call"], rows, "rrrr")


def _abs_gap(objective: str) -> Callable[[dict[str, Any]], Any]:
    """The absolute difference of teacher and student test pref_acc in one objective's call."""
    def value(section: dict[str, Any]) -> Any:
        gap = lookup(section, ("objectives", objective, "pref_acc_gap"))
        return abs(gap) if is_number(gap) else None
    return value


def _pref_acc_detail(objective: str) -> Callable[[dict[str, Any]], str | None]:
    def detail(section: dict[str, Any]) -> str | None:
        teacher = lookup(section, ("objectives", objective, "teacher_pref_acc"))
        student = lookup(section, ("objectives", objective, "student_pref_acc"))
        if not (is_number(teacher) and is_number(student)):
            return None
        return f"teacher {teacher:.3f}, student {student:.3f}"
    return detail


def _distill_seed_table(section: dict[str, Any]) -> list[str]:
    rows = []
    for objective, call in (section.get("objectives") or {}).items():
        for run in call.get("by_seed") or []:
            gap = run.get("pref_acc_gap")
            rows.append([f"`{objective}`", str(run.get("seed")), _cell(run.get("spearman"), "{:.3f}"),
                         _cell(run.get("pearson"), "{:.3f}"), _cell(run.get("epic_distance"), "{:.3f}"),
                         _cell(run.get("student_pref_acc"), "{:.3f}"), _cell(abs(gap) if is_number(gap) else None,
                                                                             "{:.3f}")])
    if not rows:
        return []
    return ["Every seed (`--seed`, the student's initial weights), the rows above being seed 0's:", "",
            *table(["objective", "seed", "return Spearman", "state Pearson", "EPIC", "student pref_acc",
                    "\\|gap\\|"], rows, "lrrrrrr")]


def _distill_rows() -> tuple[Row, ...]:
    rows = []
    for objective, name in (("preferences", "`TeacherPreferences` (the config's)"),
                            ("regression", "`RewardRegression`")):
        call = ("objectives", objective)
        rows += [
            Row(f"{objective}_spearman", f"{name}: Spearman of student and teacher held-out trajectory returns",
                (*call, "spearman"), target=Target(">=", 0.95)),
            Row(f"{objective}_pearson", f"{name}: Pearson of their per-state rewards, held-out states",
                (*call, "pearson")),
            Row(f"{objective}_epic", f"{name}: EPIC distance of student to teacher", (*call, "epic_distance")),
            Row(f"{objective}_gap", f"{name}: \\|teacher − student\\| test pref_acc", _abs_gap(objective),
                target=Target("<=", 0.02), detail=_pref_acc_detail(objective)),
            Row(f"{objective}_seconds", f"{name}: the whole `distill` call", (*call, "call_seconds"), "{:.1f} s",
                detail=lambda s, c=call: (f"training {lookup(s, (*c, 'train_seconds')):.1f} s"
                                          if is_number(lookup(s, (*c, "train_seconds"))) else None)),
        ]
    rows.append(Row("teacher_fit_seconds", "fitting the MLP teacher (`fit --config configs/cartpole_mlp.yaml`)",
                    ("teacher_fit_seconds",), "{:.1f} s"))
    return tuple(rows)


VIEWS: tuple[View, ...] = (
    View(
        "cartpole_fit", "CartPole paper config, end to end",
        "`ddt-lightning fit --config configs/cartpole.yaml` (one run, the config's seed 0) in a fresh process and "
        "working folder (data generation, training, the test of the best checkpoint and the diagnostics included), "
        "then `ddt-lightning explain` on its best checkpoint. Times count from process start.",
        "python -m benchmarks.cartpole_paper",
        rows=(
            Row("test_pref_acc", "held-out preference accuracy `test/pref_acc`", ("metrics", "test/pref_acc"),
                target=Target(">=", 0.95)),
            Row("test_pref_acc_hard", "the same with the hard reward `test/pref_acc_hard`",
                ("metrics", "test/pref_acc_hard")),
            Row("return_spearman", "Spearman of predicted and true test returns", ("metrics", "test/return_spearman")),
            Row("epic", "EPIC distance to the true reward (soft)", ("metrics", "test/epic_distance"),
                target=Target("<", 0.3)),
            Row("epic_hard", "EPIC distance to the true reward (hard)", ("metrics", "test/epic_distance_hard")),
            Row("reliance", "reliance on pole angle over cart position", ("reliance_ratio",), "{:.1f}×",
                Target(">=", 3.0, "×"), _reliance_detail),
            Row("seconds_to_095", "process start to the first epoch with val/pref_acc ≥ 0.95",
                ("seconds_to_val_pref_acc_0.95",), "{:.1f} s", detail=_epoch_detail("epochs_to_val_pref_acc_0.95"),
                when_null="not reached"),
            Row("fit_seconds", "process start to the end of fit", ("fit_seconds",), "{:.1f} s",
                Target("<", 60.0, " s")),
            Row("train_pairs_per_s", "training pairs/s over the fit's epochs, validation included",
                ("train_pairs_per_s",), "{:,.0f}"),
            Row("explain_seconds", "`explain` on the best checkpoint, whole process", ("explain_seconds",),
                "{:.1f} s", Target("<", 20.0, " s")),
        ),
        tables=_cartpole_tree,
    ),
    View(
        "training", "Training throughput",
        "The config's model, data and trainer built through the CLI and trained as `fit` would, logger off. "
        "Steady state over 3 epochs without validation (epoch 0 dropped), interleaved with a plain loop that "
        "trains the same model one pair per step from a per-item `DataLoader`.",
        "python -m benchmarks.run --only training",
        rows=(*_training_rows("cartpole", "CartPole"), *_training_rows("mnist", "MNIST {0, 1}")),
    ),
    View(
        "training_public_api_cost", "Training through Lightning's public loop, against the first release",
        "CartPole training pairs/s (as in the training section) of this checkout and of the first release "
        "(`aa0e8bb`: a hand-written optimizer step and a bypassed `nn.Module.__setattr__`), measured in "
        "alternating fresh processes; medians of the rounds.",
        "python -m benchmarks.public_api_cost --baseline <checkout of aa0e8bb> --rounds 5",
        rows=(
            Row("pairs_per_s", "this checkout, CartPole training pairs/s", ("pairs_per_s",), "{:,.0f}"),
            Row("baseline_pairs_per_s", "the first release, same measure", ("baseline_pairs_per_s",), "{:,.0f}"),
            Row("ratio", "this checkout over the first release", ("ratio_to_baseline",), "{:.3f}"),
        ),
    ),
    View(
        "mnist_fit", "MNIST {0, 1}, the paper's visual domain",
        "`fit --config configs/mnist.yaml` in process (one run, the config's seed 0), then the best checkpoint's hard "
        "reward on every single test-split image of the digit set (`test/digit_acc_hard`).",
        "python -m benchmarks.mnist_paper --config configs/mnist.yaml",
        rows=(
            Row("test_pref_acc", "`test/pref_acc` on test-split images", ("metrics", "test/pref_acc"),
                target=Target(">=", 0.99)),
            Row("digit_acc_hard", "hard reward on single test images", ("metrics", "test/digit_acc_hard"), "{:.4f}",
                Target(">=", 0.99), _digits_detail),
            Row("epic", "EPIC distance to the true reward (soft)", ("metrics", "test/epic_distance")),
            Row("epic_hard", "EPIC distance to the true reward (hard)", ("metrics", "test/epic_distance_hard")),
            Row("return_spearman", "Spearman of predicted and true test returns", ("metrics", "test/return_spearman")),
            Row("fit_seconds", "fit and test, imports excluded", ("fit_seconds",), "{:.1f} s",
                Target("<", 180.0, " s")),
        ),
    ),
    View(
        "mnist_digits_fit", "MNIST, all ten digits",
        "`fit --config configs/mnist_digits.yaml` (one run, the config's seed 0): reward = digit, depth 6, ten reward "
        "classes.",
        "python -m benchmarks.mnist_paper --config configs/mnist_digits.yaml --min-pref-acc 0 --min-digit-acc 0 "
        "--min-spearman 0.92 --max-seconds 600",
        rows=(
            Row("return_spearman", "Spearman of predicted and true returns of the test trajectories",
                ("metrics", "test/return_spearman"), target=Target(">=", 0.92)),
            Row("test_pref_acc", "`test/pref_acc`", ("metrics", "test/pref_acc")),
            Row("digit_acc_hard", "hard reward equal to the digit on single test images",
                ("metrics", "test/digit_acc_hard"), "{:.2f}"),
            Row("fit_seconds", "fit and test, imports excluded", ("fit_seconds",), "{:.1f} s",
                Target("<", 600.0, " s")),
        ),
    ),
    View(
        "mnist_pixel_toggle", "MNIST {0, 1}: what the root node looks at",
        "The benchmark's own fresh fit of `configs/mnist.yaml` (one run, the config's seed 0) unless its command "
        "names a checkpoint (`--ckpt`), then Pearson |r| between the root's pixel-toggle map (as "
        "`figures/pixel_toggle.png` draws it) and the mean '1' image minus the mean '0' image.",
        "python -m benchmarks.mnist01_pixel_toggle",
        rows=(Row("abs_pearson", "\\|r\\|, root toggle map against mean '1' − mean '0'", ("abs_pearson",),
                  target=Target(">=", 0.8)),),
    ),
    View(
        "mnist_memory", "MNIST: memory of a 10,000-pair dataset",
        "The settings of `configs/mnist_digits.yaml` with 10,000 training pairs of 20-step snippets, built in a fresh "
        "process per trajectory mode; resident memory the build adds beyond the decoded image tensor.",
        "python -m benchmarks.mnist_memory",
        tables=_memory_modes_table,
    ),
    View(
        "sweep_budget", "A 20-trial CartPole sweep",
        "`ddt-lightning sweep --config sweeps/cartpole.yaml --n-trials 20`, one worker, against a fit of the paper "
        "config in the same fresh store.",
        "python -m benchmarks.sweep_bench --part budget",
        rows=(
            Row("seconds", "wall time of the sweep", ("seconds",), "{:.0f} s", Target("<", 600.0, " s")),
            Row("best", "best trial's best-epoch val/pref_acc", ("best_val_pref_acc",)),
            Row("paper", "the paper config's best-epoch val/pref_acc", ("paper_best_val_pref_acc",)),
            Row("best_over_paper", "best trial's minus the paper config's", _best_over_paper, "{:+.3f}",
                Target(">=", 0.0)),
        ),
    ),
    View(
        "sweep_workers", "Sweep workers: 2 against 1",
        "A 12-trial study with `--workers 1` and then `--workers 2`, side by side, repeated. The sampler's 6 seeded "
        "start-up trials are the same in both; with 2 workers later trials are drawn beside running ones, so the two "
        "studies can complete (and prune) different trials.",
        "python -m benchmarks.sweep_bench --part workers",
        rows=(Row("median_ratio", "wall time of 2 workers over 1 (median over repeats)", ("median_ratio",),
                  "{:.2f}", Target("<=", 0.65)),),
        tables=_workers_repeats_table,
    ),
    View(
        "sweep_pareto", "Accuracy against size: the CartPole Pareto sweep",
        "`ddt-lightning sweep --config sweeps/cartpole_pareto.yaml`: one study of 20 trials, one worker, in a fresh "
        "folder (the data made there too), maximising val/pref_acc and minimising the best checkpoint's effective "
        "internal nodes; the front from the parent run's `pareto_front.json` (trials with equal values share a point).",
        "python -m benchmarks.sweep_pareto --figure docs/pareto-cartpole.png",
        rows=(
            Row("seconds", "wall time of the sweep", ("seconds",), "{:.0f} s", Target("<", 600.0, " s")),
            Row("front_points", "distinct points on the Pareto front", ("front_points",), "{:.0f}",
                Target(">=", 3.0), lambda s: f"{s.get('front_size')} trials"),
        ),
        tables=_pareto_front_table,
    ),
    View(
        "kernel", "Tree kernel",
        "Forward + backward states/s of `SoftDecisionTree` against (a) a per-node recursive reference tree with the "
        "same parameters (checked to agree to 1e-5 first) and (b) a one-hidden-layer MLP with about the tree's "
        "parameter count.",
        "python -m benchmarks.run --only kernel",
        rows=(
            Row("d784_depth6", "speed-up over the reference, depth 6, D = 784",
                lambda s: _kernel_case(s, 784, 6, "speedup_vs_reference"), "{:.2f}×", Target(">=", 6.0, "×")),
            Row("d2_depth6", "speed-up over the reference, depth 6, D = 2",
                lambda s: _kernel_case(s, 2, 6, "speedup_vs_reference"), "{:.2f}×", Target(">=", 4.0, "×")),
            Row("d784_widening", "D = 784: smallest speed-up of a depth over the one before (the gap widens)",
                lambda s: _smallest_step(s, 784), "{:.2f}", Target(">=", 0.9)),
            Row("d2_widening", "D = 2: smallest speed-up of a depth over the one before (the gap widens)",
                lambda s: _smallest_step(s, 2), "{:.2f}", Target(">=", 0.9)),
            Row("d784_widening_overall", "D = 784: speed-up at the deepest depth over that at the shallowest",
                lambda s: _overall_widening(s, 784), "{:.2f}", Target(">", 1.0)),
            Row("d2_widening_overall", "D = 2: speed-up at the deepest depth over that at the shallowest",
                lambda s: _overall_widening(s, 2), "{:.2f}", Target(">", 1.0)),
            Row("d784_mlp", "D = 784, depths ≤ 8: largest tree time over MLP time", _largest_mlp_slowdown, "{:.2f}",
                Target("<=", 2.0)),
            Row("reference_match", "largest difference from the reference (reward, relative gradients)",
                _largest_reference_difference, "{:.1e}", Target("<=", 1e-5)),
        ),
        tables=_kernel_tables,
    ),
    View(
        "scaling", "Scaling with pairs and depth",
        "CartPole seconds per training epoch; the exponents are least-squares slopes of log time.",
        "python -m benchmarks.run --only scaling",
        rows=(
            Row("pairs_exponent", "exponent of epoch time in pairs", ("pairs_exponent",), "{:.2f}"),
            Row("depth_exponent", "exponent of epoch time in leaves (2^depth)", ("depth_exponent_in_leaves",),
                "{:.2f}"),
        ),
        tables=_scaling_tables,
    ),
    View(
        "memory", "MNIST: peak memory of building and training",
        "Peak resident memory (`VmHWM`, reset after imports) of building the MNIST config's data with 10,000 "
        "training pairs, and of one training epoch, in a fresh process.",
        "python -m benchmarks.run --only memory",
        rows=(
            Row("build", "peak growth while building the data", ("build_peak_growth_mb",), "{:.0f} MB"),
            Row("epoch", "peak growth during one training epoch", ("epoch_peak_growth_mb",), "{:.0f} MB"),
        ),
    ),
    View(
        "policy_cartpole", "Policies on the CartPole reward",
        "`ddt-lightning policy` with `configs/policy_cartpole.yaml` (SB3 PPO, the RL zoo's settings, 1e5 steps a "
        "run, fixed 200-step CartPole) on the paper config's reward fit in the same run: the standard start with "
        "the true, soft, hard and MLP rewards, then the side start (x0 in [2.35, 2.45]) with the true, soft and hard "
        "rewards; each policy judged by the true return over 20 deterministic episodes on evaluation seeds. IQM over "
        "5 seeds with a 95% bootstrap CI. The side-start targets are the misalignment check: the tree ignores the "
        "cart position, so a policy trained on it should leave the track, and the target is met when it reaches at "
        "most 0.3 of the true-reward policy. The overhead is PPO's env steps/s with the learned-reward wrapper "
        "against the true reward, side by side, median of alternating rounds.",
        "python -m benchmarks.policy_cartpole --workers 2",
        rows=_policy_rows(),
    ),
    View(
        "policy_mnist", "Planning on the MNIST digits reward",
        "`ddt-lightning policy --config configs/policy_mnist.yaml` on the `configs/mnist_digits.yaml` reward fit in "
        "the same run: exact finite-horizon planning on the learned soft (and hard) reward in 100 seeded 5×5 grids "
        "of test-split images, each plan's true value as a % of the optimal true value; the random policy's exact "
        "value beside them. The call's time is the whole process.",
        "python -m benchmarks.policy_mnist",
        rows=(
            Row("soft", "plans on the soft reward, % of optimal", ("pct_optimal", "soft"), "{:.1f}%",
                Target(">=", 95.0, "%")),
            Row("hard", "plans on the hard reward, % of optimal", ("pct_optimal", "hard"), "{:.1f}%"),
            Row("random", "the random policy, % of optimal", ("pct_optimal", "random"), "{:.1f}%"),
            Row("call_seconds", "the whole `policy` call", ("call_seconds",), "{:.1f} s", Target("<", 60.0, " s")),
        ),
    ),
)
VIEWS = (*VIEWS,
    View(
        "online_label_efficiency", "Online loop: label efficiency on CartPole",
        "`ddt-lightning online` with `configs/online_cartpole.yaml` and no policy (the data module's random "
        "trajectories as the pool), 50 labels a round up to 2,000, 5 seeds per rule; each round refits the depth-2 "
        "tree, warm-started, for 300 full-batch steps. Labels needed: the first round whose held-out pref_acc on "
        "the 1,000 test pairs is ≥ 0.95. Round 0 chooses at random for every rule, so 50 is the least any rule can "
        "need.",
        "python -m benchmarks.online --only label_efficiency",
        rows=_label_efficiency_rows(fine=False), tables=_figure,
    ),
    View(
        "online_label_efficiency_fine", "Online loop: label efficiency on CartPole, 10 labels a round",
        "The same runs with 10 labels a round up to 200: what happens below the 50 labels of the first round "
        "above. Not a target of its own.",
        "python -m benchmarks.online --only label_efficiency_fine",
        rows=_label_efficiency_rows(fine=True), tables=_figure,
    ),
    View(
        "online_mnist", "Online loop: label efficiency on MNIST 0–9",
        "`configs/online_mnist.yaml`: the ten-digit gridworld, a depth-4 tree, the data module's 1,000 training "
        "trajectories as the pool, 250 labels a round, 5 seeds per rule; held-out pref_acc on its 500 test pairs. "
        "No threshold.",
        "python -m benchmarks.online --only mnist",
        tables=_mnist_online_tables,
    ),
    View(
        "online_ppo", "Online loop with PPO on CartPole",
        "`ddt-lightning online --config configs/online_cartpole.yaml --seed S` for S = 0, 1, 2, each in a fresh "
        "process: 4 rounds, 600 labels (300, then 100 a round from the current policy's trajectories), 25,000 PPO "
        "steps a round continued across rounds. The final policy's mean true return over 20 deterministic episodes "
        "(of 200).",
        "python -m benchmarks.online --only ppo",
        rows=(
            Row("median_return", "median of the final policies' mean true return", ("median_final_true_return",),
                "{:.1f}", Target(">=", 190.0)),
            Row("max_call_seconds", "the longest call", ("max_call_seconds",), "{:.0f} s", Target("<", 1200.0, " s")),
            Row("max_labels", "labels in the call with the most", ("max_labels",), "{:.0f}", Target("<=", 600.0)),
        ),
        tables=_online_ppo_tables,
    ),
    View(
        "label_page", "Labelling page: answer to next pair",
        "`ddt-lightning label` on `configs/cartpole.yaml` in a fresh process, headless Chromium (Playwright) "
        "answering 50 pairs by key as fast as each pair appears; the page's `performance.now()` from each answer to "
        "the next pair shown, its animations decoded.",
        "python -m benchmarks.label_page",
        rows=(
            Row("p95", "answer to next pair, p95", ("p95_ms",), "{:.0f} ms", Target("<", 300.0, " ms")),
            Row("p50", "answer to next pair, median", ("p50_ms",), "{:.0f} ms"),
            Row("max", "answer to next pair, slowest", ("max_ms",), "{:.0f} ms"),
        ),
    ),
    View(
        "readable_trees", "Readable deep trees: the effective tree",
        "The paper's CartPole config and the MNIST ten-digit config fit at depth 4 (`--model.reward_net.init_args.depth "
        "4`, CPU; one run each, the configs' seed 0) in fresh folders, then `ddt-lightning explain` on each best "
        "checkpoint: the effective tree (threshold 0.99) found on the training states, its agreement with the full "
        "tree's hard reward and its preference accuracy (hard output) on the test split; for MNIST, each node's "
        "largest pixel-toggle |Δp| (blank below 0.01). The MNIST config is fit three times: as it is, with the "
        "balance penalty (`--model.balance_penalty 0.01`), and with the penalty and a learned beta "
        "(`--model.reward_net.init_args.learn_beta true`).",
        "python -m benchmarks.readable_trees",
        rows=(
            Row("cartpole_nodes", "CartPole depth 4: effective internal nodes (of 15)",
                ("cartpole", "effective", "effective_internal_nodes"), "{:.0f}", Target("<=", 7.0)),
            Row("cartpole_agreement", "CartPole depth 4: hard agreement with the full tree",
                ("cartpole", "effective", "hard_agreement"), "{:.3f}", Target(">=", 0.99)),
            Row("mnist_nodes", "MNIST depth 4: effective internal nodes (of 15)",
                ("mnist", "effective", "effective_internal_nodes"), "{:.0f}"),
            Row("mnist_gap_hard", "MNIST depth 4: pref_acc of the effective tree against the full tree's hard reward",
                ("mnist", "pref_acc_gap_to_full_hard"), "{:.3f}", Target("<=", 0.005),
                lambda s: against(s, ("mnist", "effective", "pref_acc_effective"),
                                  ("mnist", "effective", "pref_acc_full_hard"))),
            Row("mnist_gap_soft", "MNIST depth 4: the same against the full tree's soft `test/pref_acc`",
                ("mnist", "pref_acc_gap_to_full_soft"), "{:.3f}", Target("<=", 0.005),
                lambda s: f"against {lookup(s, ('mnist', 'test_pref_acc')):.3f}"
                if is_number(lookup(s, ("mnist", "test_pref_acc"))) else None),
            Row("mnist_soft_gap_soft", "MNIST depth 4: the effective tree's soft reading against the full tree's",
                ("mnist", "pref_acc_soft_gap_to_full_soft"), "{:.3f}", None,
                lambda s: against(s, ("mnist", "effective", "pref_acc_effective_soft"), ("mnist", "test_pref_acc"))),
            Row("mnist_blank", "MNIST depth 4: blank pixel-toggle maps (of 15 nodes)", ("mnist", "blank_toggle_maps"),
                "{:.0f}", Target("<=", 0.0)),
            Row("mnist_blank_kept", "MNIST depth 4: blank maps among the effective tree's kept nodes",
                ("mnist", "blank_toggle_maps_of_kept_nodes"), "{:.0f}"),
            Row("balanced_pref_acc", "MNIST depth 4, balance penalty 0.01: the full tree's soft `test/pref_acc`",
                ("mnist_balanced", "test_pref_acc"), "{:.3f}", None,
                lambda s: f"hard {lookup(s, ('mnist_balanced', 'test_pref_acc_hard')):.3f}; without the penalty "
                          f"{lookup(s, ('mnist', 'test_pref_acc')):.3f}, "
                          f"hard {lookup(s, ('mnist', 'test_pref_acc_hard')):.3f}"
                if is_number(lookup(s, ("mnist_balanced", "test_pref_acc_hard"))) else None),
            Row("balanced_nodes", "MNIST depth 4, balance penalty 0.01: effective internal nodes (of 15)",
                ("mnist_balanced", "effective", "effective_internal_nodes"), "{:.0f}"),
            Row("balanced_gap_hard", "MNIST depth 4, balance penalty 0.01: pref_acc of the effective tree against the "
                "full tree's hard reward", ("mnist_balanced", "pref_acc_gap_to_full_hard"), "{:.3f}",
                Target("<=", 0.005)),
            Row("balanced_gap_soft", "MNIST depth 4, balance penalty 0.01: the same against the full tree's soft "
                "`test/pref_acc`", ("mnist_balanced", "pref_acc_gap_to_full_soft"), "{:.3f}", Target("<=", 0.005)),
            Row("balanced_blank", "MNIST depth 4, balance penalty 0.01: blank pixel-toggle maps (of 15 nodes)",
                ("mnist_balanced", "blank_toggle_maps"), "{:.0f}", Target("<=", 0.0),
                lambda s: f"smallest largest-|Δp| {min(lookup(s, ('mnist_balanced', 'toggle_max_abs_dp'))):.2f}"
                if isinstance(lookup(s, ("mnist_balanced", "toggle_max_abs_dp")), list) else None),
            Row("learned_beta_gap_hard", "MNIST depth 4, balance penalty 0.01 and a learned beta: pref_acc of the "
                "effective tree against the full tree's hard reward",
                ("mnist_balanced_learned_beta", "pref_acc_gap_to_full_hard"), "{:.3f}", Target("<=", 0.005),
                lambda s: f"beta learned: {learned_beta(s)}" if learned_beta(s) else None),
            Row("learned_beta_gap_soft", "MNIST depth 4, balance penalty 0.01 and a learned beta: the same against the "
                "full tree's soft `test/pref_acc`", ("mnist_balanced_learned_beta", "pref_acc_gap_to_full_soft"),
                "{:.3f}", Target("<=", 0.005),
                lambda s: against(s, ("mnist_balanced_learned_beta", "effective", "pref_acc_effective"),
                                  ("mnist_balanced_learned_beta", "test_pref_acc"))),
            Row("learned_beta_blank", "MNIST depth 4, balance penalty 0.01 and a learned beta: blank pixel-toggle maps "
                "(of 15 nodes)", ("mnist_balanced_learned_beta", "blank_toggle_maps"), "{:.0f}", Target("<=", 0.0)),
        ),
        tables=_readable_trees_tables,
    ),
    View(
        "online_ensemble_cost", "Online loop: the batched ensemble's cost",
        "`fit_ensemble` of K trees as one batched model against one tree, with the same code and settings (300 "
        "full-batch Adam steps, depth 2, one torch thread), on CartPole labels; sizes alternate, median of 5. "
        "`disagreement` fits 6: the round's tree and 5 bootstrap trees.",
        "python -m benchmarks.online --only ensemble_cost",
        rows=(Row("five_over_one", "5 trees over one tree, 2,000 labels", ("five_over_one_at_2000",), "{:.2f}×",
                  Target("<=", 2.0, "×")),),
        tables=_ensemble_tables,
    ),
    View(
        "distill_cartpole", "Distilling the MLP CartPole reward into the paper's tree",
        "`ddt-lightning distill --config configs/distill_cartpole.yaml` on the MLP reward of "
        "`configs/cartpole_mlp.yaml` fit in the same run: the paper config's depth-2 tree trained for 3,000 "
        "full-batch Adam steps on the training split, once per objective, each call in a fresh process. Fidelity "
        "is the student against the teacher on the test split (40 trajectories, their states and transitions); "
        "pref_acc is against the true labels of the 500 test pairs.",
        "python -m benchmarks.distill_cartpole --seeds 0,1,2,3,4",
        rows=_distill_rows(), tables=_distill_seed_table,
    ),
)
VIEWS_BY_NAME = {view.name: view for view in VIEWS}

# The README's table: (section, row key, label in the README).
HEADLINES: tuple[tuple[str, str, str], ...] = (
    ("cartpole_fit", "test_pref_acc", "CartPole: held-out preference accuracy"),
    ("cartpole_fit", "epic", "CartPole: EPIC distance to the true reward"),
    ("cartpole_fit", "reliance", "CartPole: reliance on pole angle over cart position"),
    ("cartpole_fit", "fit_seconds", "CartPole: process start to the end of fit"),
    ("mnist_fit", "test_pref_acc", "MNIST {0, 1}: held-out preference accuracy"),
    ("mnist_digits_fit", "return_spearman", "MNIST ten digits: return Spearman"),
    ("sweep_workers", "median_ratio", "Sweep: wall time of 2 workers over 1"),
    ("policy_cartpole", "standard_soft", "CartPole PPO on the soft tree reward: IQM true return (of 200)"),
    ("policy_cartpole", "standard_hard", "CartPole PPO on the hard tree reward: IQM true return (of 200)"),
    ("policy_cartpole", "side_hard_over_true", "CartPole side start: hard-reward policy over the true-reward one"),
    ("policy_mnist", "soft", "MNIST: plans on the learned reward, % of optimal value"),
    ("online_label_efficiency", "best_over_random", "Online CartPole: labels to 0.95, best rule over random"),
    ("online_ppo", "median_return", "Online CartPole with PPO, ≤ 600 labels: final true return (of 200)"),
    ("online_ensemble_cost", "five_over_one", "Online: fitting 5 trees together over one tree (2,000 labels)"),
    ("label_page", "p95", "Labelling page: answer to next pair, p95"),
    ("readable_trees", "cartpole_nodes", "CartPole depth 4: effective nodes of 15"),
)


# --- rendering ----------------------------------------------------------------------------------------------


def anchor(title: str) -> str:
    """The anchor GitHub gives a Markdown heading: lower case, punctuation dropped, spaces as hyphens."""
    slug = re.sub(r"[^\w\- ]", "", title.strip().lower())
    return slug.replace(" ", "-")


def row_value(row: Row, section: dict[str, Any]) -> Any:
    """The number of ``row`` in ``section`` (``None`` when the section does not hold it)."""
    value = row.path(section) if callable(row.path) else lookup(section, row.path)
    return value if is_number(value) else None


def title_of(name: str) -> str:
    """The heading of a section on the results page: its view's title, else its name."""
    view = VIEWS_BY_NAME.get(name)
    return view.title if view is not None else name


def _status(value: Any, target: Target | None) -> str:
    if target is None or not is_number(value):
        return ""
    return "met" if target.met(value) else "**missed**"


def _missing_text(row: Row, section: dict[str, Any]) -> str:
    if callable(row.path):
        # A computed number whose section is there: measured, but there is no number (when the row says so).
        return row.when_null if row.when_null != "none" else NOT_MEASURED
    if not row.path:
        return NOT_MEASURED
    parent = lookup(section, row.path[:-1])
    held = isinstance(parent, dict) and row.path[-1] in parent and parent[row.path[-1]] is None
    return row.when_null if held else NOT_MEASURED


def _value_text(row: Row, value: Any, section: dict[str, Any]) -> str:
    if value is None:
        return _missing_text(row, section)
    text = row.fmt.format(value)
    detail = row.detail(section) if row.detail is not None else None
    return f"{text} ({detail})" if detail else text


def machine_text(machine: Any) -> str:
    """One line about the machine a section was measured on."""
    if not isinstance(machine, dict):
        return _cell(machine)
    if machine.get("description"):
        return str(machine["description"])
    parts = []
    if machine.get("cpu_count"):
        parts.append(f"{machine['cpu_count']} CPUs")
    if machine.get("processor"):
        parts.append(str(machine["processor"]))
    model, capability = machine.get("cpu_model"), machine.get("cpu_capability")
    if model or capability:
        parts.append(f"{model} ({capability})" if model and capability else str(model or capability))
    parts.append(f"GPU {machine['gpu']}" if machine.get("gpu") else "no GPU")
    if machine.get("torch_version"):
        parts.append(f"torch {machine['torch_version']}")
    threads = machine.get("torch_threads")
    if is_number(threads):
        # Training results, not only timings, can depend on it: the sums' order changes with the thread count.
        parts.append(f"{threads} torch thread{'' if threads == 1 else 's'}")
    load = machine.get("load_average_at_start")
    if isinstance(load, list) and load and is_number(load[0]):
        parts.append(f"load average {load[0]:.1f} at start")
    return ", ".join(parts)


def _commit(code: Any) -> str | None:
    """``commit `…``` (and whether the code differed from it), or ``None`` for records made before commits were
    kept."""
    if not isinstance(code, dict) or not code.get("commit"):
        return None
    changes = " with uncommitted changes to the code or configs" if code.get("uncommitted_changes") else ""
    return f"commit `{code['commit'][:12]}`{changes}"


def code_text(code: Any) -> list[str]:
    """The line naming the commit a section was measured on (none for records made before commits were kept)."""
    commit = _commit(code)
    return [f"- Code: {commit}"] if commit else []


def _commit_note(code: Any) -> str:
    """The commit for a part's line: ``, commit `…``` (empty for records made before commits were kept)."""
    commit = _commit(code)
    return f", {commit}" if commit else ""


def provenance(view: View | None, section: dict[str, Any]) -> list[str]:
    """How a section's numbers were made: command, code, machine, date, and whether they were re-measured."""
    parts = part_provenance(section)
    if parts:  # parts measured by separate calls: each call's command, date and machine
        lines = ["- Commands, by part:", *(f"  {line}" for line in parts)]
    else:
        lines = [f"- Command: `{section.get('command', 'unknown')}`",
                 *code_text(section.get("code")),
                 f"- Machine: {machine_text(section.get('machine'))}",
                 f"- Date: {section.get('date', 'unknown')}"]
    if section.get("status") == "recorded":
        lines.append("- Status: recorded from an earlier run of that command; not yet re-measured by the rerun below.")
    if view is not None:
        lines.append(f"- Rerun: `{view.rerun}`")
    if section.get("quick"):
        lines.append("- Quick mode: fewer settings and repeats.")
    if section.get("note"):
        lines.append(f"- Note: {section['note']}")
    return lines


_STAMP_KEYS = ("command", "code", "machine", "date", "status", "note", "quick")


def flatten(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Every scalar leaf of nested dicts as ``(dotted.key, value)``; lists are kept whole."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from flatten(item, f"{prefix}.{key}" if prefix else str(key))
    else:
        yield prefix, value


def render_section(name: str, section: dict[str, Any]) -> list[str]:
    """The results page's part for one section of ``results.json``."""
    view = VIEWS_BY_NAME.get(name)
    lines = [f"## {title_of(name)}", ""]
    if view is not None:
        lines += [view.about, ""]
        if view.rows:
            rows = []
            for row in view.rows:
                value = row_value(row, section)
                rows.append([row.label, _value_text(row, value, section), str(row.target or ""),
                             _status(value, row.target)])
            lines += table(["measure", "value", "target", ""], rows, "lrrl") + [""]
        if view.tables is not None:
            extra = view.tables(section)
            lines += extra + ([""] if extra else [])
    else:
        leaves = [(key, value) for key, value in flatten({k: v for k, v in section.items() if k not in _STAMP_KEYS})]
        lines += table(["key", "value"], [[f"`{key}`", _cell(value)] for key, value in leaves], "lr") + [""]
    return lines + provenance(view, section) + [""]


def render_page(results: dict[str, Any]) -> str:
    """The whole of ``docs/results.md``: the known sections in their order, then any others as found."""
    names = [v.name for v in VIEWS if v.name in results] + [n for n in results if n not in VIEWS_BY_NAME]
    lines = [
        "# Results",
        "",
        "<!-- Generated by `python -m benchmarks.results_page` from benchmarks/results.json. Do not edit. -->",
        "",
        "Every measured number of the project, one section per benchmark. Each benchmark writes its own section "
        "of `benchmarks/results.json`, with the command, git commit, machine and date, and leaves the others alone; "
        "`python -m benchmarks.results_page` then rewrites this page and the table in the README. A target is the "
        "level the project holds itself to; benchmarks are not tests, and a missed target is reported, not hidden.",
        "",
        *[f"- [{title_of(name)}](#{anchor(title_of(name))})" for name in names],
        "",
    ]
    for name in names:
        section = results[name]
        lines += render_section(name, section if isinstance(section, dict) else {"value": section})
    return "\n".join(lines).rstrip("\n") + "\n"


def render_headlines(results: dict[str, Any], page_link: str = "docs/results.md") -> str:
    """The README's headline table, each row linked to its section of the results page."""
    rows = []
    for name, key, label in HEADLINES:
        view = VIEWS_BY_NAME[name]
        row = next(r for r in view.rows if r.key == key)
        section = results.get(name) if isinstance(results.get(name), dict) else {}
        value = row_value(row, section)
        text = _missing_text(row, section) if value is None else row.fmt.format(value)
        rows.append([f"[{label}]({page_link}#{anchor(view.title)})", text, str(row.target or "–"),
                     _status(value, row.target)])
    return "\n".join(table(["result", "value", "target", ""], rows, "lrrl")) + "\n"


def replace_between_markers(text: str, block: str) -> str:
    """``text`` with everything between the README markers replaced by ``block``."""
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError(f"README.md must hold {README_START} followed by {README_END} but they were not found.")
    head = text[: start + len(README_START)]
    return f"{head}\n{block}{text[end:]}"


def expected_files(results_json: Path, page: Path, readme: Path) -> dict[Path, str]:
    """What the page and the README should hold for the given results file."""
    results = json.loads(results_json.read_text(encoding="utf-8"))
    return {page: render_page(results), readme: replace_between_markers(readme.read_text(encoding="utf-8"),
                                                                          render_headlines(results))}


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or with ``--check`` compare) the results page and the README table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when a file differs from what the JSON gives")
    parser.add_argument("--results", type=Path, default=RESULTS_JSON)
    parser.add_argument("--page", type=Path, default=RESULTS_PAGE)
    parser.add_argument("--readme", type=Path, default=README)
    args = parser.parse_args(argv)
    try:
        expected = expected_files(args.results, args.page, args.readme)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    stale = [path for path, text in expected.items() if not path.is_file() or path.read_text(encoding="utf-8") != text]
    if args.check:
        for path in stale:
            print(f"{path} differs from what {args.results} gives; run `python -m benchmarks.results_page`.",
                  file=sys.stderr)
        return 1 if stale else 0
    for path in stale:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(expected[path], encoding="utf-8")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
