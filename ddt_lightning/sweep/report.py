"""What a sweep prints: one line per finished trial, a progress bar over the budget, the summary table."""

from __future__ import annotations

import sys

from optuna.trial import FrozenTrial
from tqdm import tqdm

from ddt_lightning.sweep.config import SweepConfig
from ddt_lightning.sweep.runs import CHILD_RUN_ATTR
from ddt_lightning.sweep.space import short_names
from ddt_lightning.sweep.trials import EPIC_ATTR, TIE_BREAK_ATTR, count_trials, rank_front_first, rank_trials
from ddt_lightning.sweep.worker import Session


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


def _front_rows(session: Session, trials: list[FrozenTrial], top: int, keys: list[str],
                labels: list[str]) -> tuple[list[list[str]], list[int]]:
    """With several objectives: the header (the params' ``labels``) and the top trials, the Pareto front (``*``)
    first; the front's numbers."""
    sweep = session.sweep
    front = sorted(trial.number for trial in session.study.best_trials)
    rows = [["trial", "state", "front", *(o.metric for o in sweep.objectives), "EPIC", *labels, "run_id"]]
    for trial in rank_front_first(trials, front, sweep.objectives)[:top]:
        values = trial.values or [None] * len(sweep.objectives)
        rows.append([
            str(trial.number), trial.state.name, "*" if trial.number in front else "",
            *(_format_value(value) for value in values), _format_value(trial.user_attrs.get(EPIC_ATTR)),
            *(_format_value(trial.params.get(key)) for key in keys), str(trial.user_attrs.get(CHILD_RUN_ATTR, "")),
        ])
    return rows, front


def summary_table(session: Session, top: int) -> str:
    """The top trials, best first: number, state, objective, tie-break, params, MLflow run id; with several
    objectives the Pareto front first, each objective's value and EPIC in place of objective and tie-break."""
    sweep = session.sweep
    trials = session.study.get_trials(deepcopy=False)
    front: list[int] | None = None
    keys = [param.key for param in sweep.space]
    names = short_names(keys)
    labels = [names[key] for key in keys]
    if sweep.objectives:
        rows, front = _front_rows(session, trials, top, keys, labels)
    else:
        rows = [["trial", "state", sweep.objective.metric, sweep.objective.tie_break_metric or "tie-break",
                 *labels, "run_id"]]
        for trial in rank_trials(trials, sweep.objective)[:top]:
            tie = trial.user_attrs.get(TIE_BREAK_ATTR)
            rows.append([
                str(trial.number), trial.state.name,
                "" if trial.value is None else f"{trial.value:.4f}", "" if tie is None else f"{tie:.4f}",
                *(_format_value(trial.params.get(key)) for key in keys),
                str(trial.user_attrs.get(CHILD_RUN_ATTR, "")),
            ])
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * width for width in widths))
    tally = count_trials(trials).tally()
    if front is not None:
        lines.insert(0, f"Pareto front: {len(front)} trial{'' if len(front) == 1 else 's'} "
                        f"({', '.join(map(str, front))})")
    return f"study {sweep.study_name!r}: {tally}; parent run {session.parent_run_id}\n" + "\n".join(lines)


def trial_line(trial: FrozenTrial, sweep: SweepConfig) -> str:
    """One finished trial in a line: number, state, objective (or each one), the searched params (short names),
    seconds."""
    names = short_names([param.key for param in sweep.space])
    if sweep.objectives:
        values = trial.values or [None] * len(sweep.objectives)
        scores = " ".join(f"{o.metric}={'-' if v is None else _format_value(v)}" for o, v in zip(sweep.objectives,
                                                                                                    values))
    else:
        scores = f"{sweep.objective.metric}={'-' if trial.value is None else f'{trial.value:.4f}'}"
    params = " ".join(f"{names[key]}={_format_value(trial.params[key])}" for key in names if key in trial.params)
    seconds = trial.duration.total_seconds() if trial.duration is not None else 0.0
    return f"trial {trial.number} {trial.state.name} {scores} {params} {seconds:.1f}s"


class Progress:
    """One bar over the study's budget (shown only on a terminal) and a line for each trial as it finishes.

    Trials that finished before this sweep started count towards the bar but get no line.
    """

    def __init__(self, session: Session) -> None:
        self.sweep = session.sweep
        trials = session.study.get_trials(deepcopy=False)
        self.reported = {t.number for t in trials if t.state.is_finished()}
        finished = count_trials(trials).finished
        # disable=None: no bar when stderr is not a terminal (a log file gets the trial lines only).
        self.bar = tqdm(total=self.sweep.n_trials, initial=min(finished, self.sweep.n_trials), unit="trial",
                        desc=self.sweep.study_name, disable=None, dynamic_ncols=True)

    def __call__(self, session: Session) -> None:
        """Print the trials finished since the last call, by any worker, and move the bar."""
        trials = session.study.get_trials(deepcopy=False)
        new = [t for t in trials if t.state.is_finished() and t.number not in self.reported]
        for trial in sorted(new, key=lambda t: (t.datetime_complete or t.datetime_start, t.number)):
            self.bar.write(trial_line(trial, self.sweep), file=sys.stdout)
            sys.stdout.flush()  # a log file or pipe gets each line as its trial ends
            self.reported.add(trial.number)
        self.bar.n = min(count_trials(trials).finished, self.sweep.n_trials)
        self.bar.refresh()

    def close(self) -> None:
        """Take the bar off the terminal."""
        self.bar.close()
