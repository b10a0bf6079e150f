"""The alignment report as a short Markdown page (``alignment/report.md``)."""

from __future__ import annotations

from typing import Any


def _fmt(value: Any) -> str:
    if value is None:
        return "undefined"
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def _row(cells: list[Any]) -> str:
    return "| " + " | ".join(_fmt(cell) for cell in cells) + " |"


def report_markdown(report: dict[str, Any], title: str = "Alignment report") -> str:
    """A short Markdown summary of :func:`~ddt_lightning.diagnostics.alignment_report` and its notes.

    The soft and hard readings of the reward are columns; the hard one only where the report has it.
    """
    readings = list(report["pref_acc"])
    lines = [f"# {title}", "", f"Held-out data: {report['held_out']} ({report['num_test_trajectories']} "
             f"trajectories, {report['num_test_states']} states)."]
    if "reward_net" in report:
        lines.append(f"Reward network: {report['reward_net']}.")
    lines += ["", _row(["measure", *readings]), "|" + "---|" * (1 + len(readings)),
              _row(["preference accuracy", *(report["pref_acc"][name] for name in readings)])]
    if "epic_distance" in report:
        epic = report["epic_distance"]
        label = "EPIC distance to the true reward (0 same, 1 opposite)"
        lines.append(_row([label, *(epic[name] for name in readings)]))
    lines.append("")
    if "soft_vs_hard" in report:
        lines += [f"Soft and hard rewards agree (soft rounded to the nearest hard value) on "
                  f"{report['soft_vs_hard']['agreement']:.1%} of held-out states; mean gap "
                  f"{report['soft_vs_hard']['mean_gap']:.3f}.", ""]
    if "effective_tree" in report:
        effective = report["effective_tree"]
        lines += [f"Effective tree: {effective['sentence']} on held-out states (a node sending ≥ "
                  f"{effective['threshold']:.0%} of the states' path mass one way is removed, and leaves of one class "
                  f"merge); preference accuracy {effective['pref_acc_effective']:.3f} against "
                  f"{effective['pref_acc_full_hard']:.3f} for the full tree's hard reward (soft rewards: "
                  f"{effective['pref_acc_effective_soft']:.3f} against {report['pref_acc']['soft']:.3f}).", ""]
    if "returns" in report:
        lines += ["| correlation with the true reward | Pearson | Spearman | Kendall |", "|---|---|---|---|"]
        for section, label in (("returns", "held-out trajectory returns"), ("state_rewards", "per-state rewards")):
            values = report[section]
            lines.append(_row([label, values["pearson"], values["spearman"], values["kendall"]]))
        lines.append("")
    if "feature_reliance" in report:
        reliance = report["feature_reliance"]
        held, box = reliance["held_out_states"], reliance["data_range"]
        lines += ["## Feature reliance", "", f"Method: {reliance['method']}.", "",
                  "| feature | learned (held-out) | true (held-out) | learned (data range) | true (data range) |",
                  "|---|---|---|---|---|"]
        for name in held["learned"]:
            lines.append(_row([name, held["learned"][name], (held["true"] or {}).get(name, "n/a"),
                               box["learned"][name], (box["true"] or {}).get(name, "n/a")]))
        lines += ["", *[f"- {finding}" for finding in reliance["findings"]], ""]
    if report.get("notes"):
        lines += ["## Notes", "", *[f"- {note}" for note in report["notes"]], ""]
    return "\n".join(lines)
