"""The misalignment check: the reward's feature reliance (and its flag) beside what policies trained on it do.

The reliance numbers and findings are the alignment report's (what ``explain`` writes), computed from the learned
reward and its own data's held-out states. A feature is flagged when the report finds that the learned reward
ignores it: it largely ignores it (a share at least 3x smaller than its top feature's), or ignores it while the
true reward uses it. Read beside the side-start outcome, a flagged feature and policies that score far below the
true-reward policy, on states outside the training range, show the misalignment in behaviour: the random-policy
data hardly reach the track's edge, so a tree can ignore the cart position there and still order the preferences.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ddt_lightning.policy.results import Aggregate, format_table

IGNORED = "ignored"
IGNORED_TRUE_USES = "ignored, the true reward uses it"


@dataclass(frozen=True)
class Reliance:
    """Each feature's share of the learned and the true reward's sensitivity, the report's flag, its findings."""

    learned: dict[str, float]
    true: dict[str, float] | None
    flags: dict[str, str]
    findings: tuple[str, ...]

    @property
    def ignored(self) -> list[str]:
        """The flagged features: those the learned reward ignores."""
        return [name for name, flag in self.flags.items() if flag]


def _flag(name: str, findings: Sequence[str]) -> str:
    """The flag of one feature, read from the report's own sentences (so its rules and thresholds live there)."""
    ignored = any(f.startswith((f"It largely ignores {name} (", f"The learned reward ignores {name},"))
                  for f in findings)
    true_uses = any(f.startswith((f"The learned reward ignores {name},",
                                  f"The true reward depends on {name} only away from the held-out states"))
                    for f in findings)
    if not ignored:
        return ""
    return IGNORED_TRUE_USES if true_uses else IGNORED


def reliance_of(section: dict[str, Any]) -> Reliance:
    """The reliance of an alignment report's ``feature_reliance`` section (held-out states)."""
    shares = section["held_out_states"]
    findings = tuple(section.get("findings", ()))
    flags = {name: _flag(name, findings) for name in shares["learned"]}
    return Reliance(dict(shares["learned"]), None if shares["true"] is None else dict(shares["true"]), flags,
                    findings)


def reward_reliance(reward: Any) -> Reliance:
    """The feature reliance of a learned reward on its data's held-out states, as ``explain`` reports it."""
    from ddt_lightning.diagnostics.alignment import alignment_report
    from ddt_lightning.diagnostics.held_out import held_out_data

    datamodule = reward.data_module()
    report = alignment_report(reward.net, held_out_data(datamodule), datamodule.true_state_reward)
    return reliance_of(report["feature_reliance"])


def _join(names: Sequence[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + f" and {names[-1]}"


def _shares(shares: dict[str, float]) -> str:
    return ", ".join(f"{name} {share:.2f}" for name, share in shares.items())


# Which reward each row's policy was trained on.
TRAINED_ON = {"soft": "tree", "hard": "tree", "mlp": "mlp"}
HEADER = ("variant", "reward's reliance (share)", "flag", "IQM true return [95% CI]", "% of true",
          "states out of range")


def misalignment_rows(reliances: dict[str, Reliance], aggregates: dict[str, Aggregate]) -> list[list[str]]:
    """One row per variant: the reliance of the reward it was trained on, its flag, and the policies' outcome.

    ``reliances`` holds the tree's (``"tree"``) and, with the mlp variant, the MLP's (``"mlp"``) reliance; the
    ``true`` row shows the true reward's shares.
    """
    rows = []
    for name, row in aggregates.items():
        reliance = reliances.get(TRAINED_ON.get(name, ""))
        if name == "true":
            shares, flag = _shares(reliances["tree"].true) if reliances["tree"].true else "-", "-"
        elif reliance is not None:
            shares = _shares(reliance.learned)
            flag = "; ".join(f"{reliance.flags[name].replace('ignored', f'ignores {name}', 1)}"
                             for name in reliance.ignored) or "-"
        else:
            shares, flag = "-", "-"
        rows.append([name, shares, flag, f"{row.iqm:.1f} [{row.ci_low:.1f}, {row.ci_high:.1f}]",
                     "-" if row.pct_true is None else f"{row.pct_true:.1f}", f"{100 * row.out_of_range_share:.1f}%"])
    return rows


def misalignment_sentence(reliance: Reliance, aggregates: dict[str, Aggregate], start: str) -> str:
    """One sentence: what the tree reward ignores, and what policies trained on it reach against the true-reward
    policy."""
    learned = [name for name in ("soft", "hard") if name in aggregates]
    reference = aggregates.get("true")
    what = f"the learned reward ignores {_join(reliance.ignored)}" if reliance.ignored \
        else "the reliance report flags no feature of the learned reward"
    what = f"{what[0].upper()}{what[1:]}"
    if not learned:
        outcome = f"; the true-reward policy reaches {reference.iqm:.1f} (IQM true return)" if reference else ""
        return (f"{what}; no policy was trained on it from the {start} start (add the soft or hard variant)"
                f"{outcome}.")
    reach = _join([f"{aggregates[name].iqm:.1f} ({name})" for name in learned])
    against = f" of the true-reward policy's {reference.iqm:.1f} (IQM true return)" if reference is not None \
        else " (IQM true return; add the true variant to compare with the true-reward policy)"
    outside = max(aggregates[name].out_of_range_share for name in learned)
    return (f"{what}; policies trained on it from the {start} start reach {reach}{against}; up to "
            f"{100 * outside:.0f}% of the states they visit lie outside the reward's training range.")


def misalignment_console(reliances: dict[str, Reliance], aggregates: dict[str, Aggregate], start: str) -> str:
    """The check for the console: the joined table, then the sentence."""
    table = format_table(HEADER, misalignment_rows(reliances, aggregates))
    return f"{table}\n{misalignment_sentence(reliances['tree'], aggregates, start)}"


def misalignment_markdown(reliances: dict[str, Reliance], aggregates: dict[str, Aggregate], start: str) -> str:
    """The check as Markdown (``policy/misalignment.md``): the joined table, the sentence, the report's findings."""
    rows = misalignment_rows(reliances, aggregates)
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "|".join("---" for _ in HEADER) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    findings = [f"- {finding}" for finding in reliances["tree"].findings]
    return "\n".join([f"# Misalignment check ({start} start)", "", *lines, "",
                      misalignment_sentence(reliances["tree"], aggregates, start), "",
                      "The learned reward's reliance findings (alignment report, held-out states):", "", *findings, ""])
