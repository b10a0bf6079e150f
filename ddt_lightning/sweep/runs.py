"""MLflow runs of a sweep: one parent run per study, one child run per trial, written with ``MlflowClient``.

Runs are created through :class:`ddt_lightning.tracking.MLFlowLogger`, so a sweep's experiment gets
the same store and artifact folder as an ordinary fit.  Pruned trials end KILLED with the tag
``optuna.trial_state=PRUNED`` (MLflow has no PRUNED status); failed ones end FAILED.  With several objectives
the parent run holds the Pareto front instead of a best trial.
"""

from __future__ import annotations

import json
from typing import Any

import matplotlib.pyplot as plt
import optuna
from mlflow.tracking import MlflowClient
from optuna.trial import FrozenTrial, TrialState

from ddt_lightning.sweep.config import SweepConfig
from ddt_lightning.sweep.figures import pareto_front_figure, study_figures
from ddt_lightning.sweep.trials import EPIC_ATTR, count_trials, rank_front_first, rank_trials
from ddt_lightning.tracking import MLFlowLogger, run_being_started, tracking_client

PARENT_RUN_ATTR = "mlflow_parent_run_id"
CHILD_RUN_ATTR = "mlflow_run_id"
RUN_STATUS = {TrialState.COMPLETE: "FINISHED", TrialState.PRUNED: "KILLED", TrialState.FAIL: "FAILED"}


def _new_run(sweep: SweepConfig, run_name: str, tags: dict[str, str]) -> str:
    logger = MLFlowLogger(experiment_name=sweep.experiment_name, run_name=run_name, tracking_uri=sweep.tracking_uri,
                          tags=tags)
    return logger.run_id


def client(sweep: SweepConfig) -> MlflowClient:
    """A client of the sweep's tracking store."""
    return tracking_client(sweep.tracking_uri)


def create_parent_run(sweep: SweepConfig, storage_url: str) -> str:
    """Start the study's parent run with the sweep file, study name and storage; return its id."""
    run_id = _new_run(sweep, sweep.study_name, {
        "optuna.study_name": sweep.study_name, "optuna.storage": storage_url, "ddt_sweep.role": "parent",
    })
    tracking = client(sweep)
    with run_being_started(tracking, run_id):
        tracking.log_text(run_id, sweep.text, "sweep.yaml")
        tracking.log_param(run_id, "study_name", sweep.study_name)
        objectives = sweep.objectives or (sweep.objective,)
        tracking.log_param(run_id, "objective", "; ".join(f"{o.direction} {o.metric}" for o in objectives))
    return run_id


def reopen_parent_run(sweep: SweepConfig, run_id: str) -> None:
    """Mark the study's parent run RUNNING again (it ended FAILED or KILLED when a sweep stopped early)."""
    tracking = client(sweep)
    if tracking.get_run(run_id).info.status != "RUNNING":
        tracking.update_run(run_id, status="RUNNING")


def create_child_run(sweep: SweepConfig, parent_run_id: str, trial: optuna.Trial, params: dict[str, Any]) -> str:
    """Start a trial's child run, tagged with its parent and trial number, with the sampled params."""
    run_id = _new_run(sweep, f"{sweep.study_name}-trial-{trial.number}", {
        "mlflow.parentRunId": parent_run_id, "optuna.study_name": sweep.study_name,
        "optuna.trial_number": str(trial.number), "optuna.trial_state": "RUNNING", "ddt_sweep.role": "trial",
    })
    tracking = client(sweep)
    for key, value in params.items():
        tracking.log_param(run_id, f"sweep.{key}", value)
    return run_id


def finish_child_run(sweep: SweepConfig, run_id: str, state: TrialState, value: float | None,
                     metrics: dict[str, float] | None = None, status: str | None = None) -> None:
    """Tag the child run with the trial's final state (and objective, or ``metrics`` of several objectives) and
    end it with the matching status (or ``status``: KILLED for a trial stopped by Ctrl-C, which Optuna calls FAIL)."""
    tracking = client(sweep)
    tracking.set_tag(run_id, "optuna.trial_state", state.name)
    if value is not None:
        tracking.log_metric(run_id, "sweep/objective", value)
    for key, metric in (metrics or {}).items():
        tracking.log_metric(run_id, key, metric)
    tracking.set_terminated(run_id, status or RUN_STATUS.get(state, "FAILED"))


def _log_study_figures(tracking: MlflowClient, run_id: str, study: optuna.Study, metric: str,
                       several: bool = False) -> list[str]:
    logged = []
    # With several objectives Optuna's plots need one target: they show the first objective.
    target = (lambda trial: trial.values[0]) if several else None
    for name, figure in study_figures(study, metric, target).items():
        tracking.log_figure(run_id, figure, f"figures/{name}.png")
        plt.close(figure)
        logged.append(name)
    return logged


def front_rows(sweep: SweepConfig, front: list[FrozenTrial]) -> list[dict[str, Any]]:
    """One row per Pareto-front trial: its number, each objective's value, EPIC, child run id and params."""
    return [{"trial": trial.number, **{o.metric: value for o, value in zip(sweep.objectives, trial.values)},
             EPIC_ATTR: trial.user_attrs.get(EPIC_ATTR), "run_id": trial.user_attrs.get(CHILD_RUN_ATTR),
             "params": trial.params} for trial in front]


def front_markdown(sweep: SweepConfig, rows: list[dict[str, Any]]) -> str:
    """The front as a Markdown table: trial, each objective, EPIC, child run."""
    metrics = [objective.metric for objective in sweep.objectives]
    lines = ["| trial | " + " | ".join(metrics) + " | EPIC | child run |",
             "| ---: | " + " | ".join("---:" for _ in metrics) + " | ---: | --- |"]
    for row in rows:
        epic = "–" if row[EPIC_ATTR] is None else f"{row[EPIC_ATTR]:.3f}"
        values = " | ".join(f"{row[metric]:.4g}" for metric in metrics)
        lines.append(f"| {row['trial']} | {values} | {epic} | {row['run_id']} |")
    return "\n".join(lines) + "\n"


def _log_pareto_front(tracking: MlflowClient, run_id: str, sweep: SweepConfig, study: optuna.Study,
                      trials: list[FrozenTrial]) -> list[str]:
    """Log the front (``pareto_front.json`` and ``.md``, its figure, its size and trials) and the study figures."""
    numbers = {trial.number for trial in study.best_trials}
    ranked = rank_front_first(trials, numbers, sweep.objectives)
    front = [trial for trial in ranked if trial.number in numbers]
    if not front:
        return []
    rows = front_rows(sweep, front)
    objectives = [{"metric": o.metric, "direction": o.direction} for o in sweep.objectives]
    tracking.log_dict(run_id, {"objectives": objectives, "trials": rows}, "pareto_front.json")
    tracking.log_text(run_id, front_markdown(sweep, rows), "pareto_front.md")
    tracking.log_metric(run_id, "pareto_front_size", len(front))
    tracking.set_tag(run_id, "pareto_front_trials", ",".join(str(trial.number) for trial in front))
    complete = [trial for trial in ranked if trial.state == TrialState.COMPLETE]
    figure = pareto_front_figure(complete, numbers, [o.metric for o in sweep.objectives])
    tracking.log_figure(run_id, figure, "figures/pareto_front.png")
    plt.close(figure)
    return ["pareto_front", *_log_study_figures(tracking, run_id, study, sweep.objective.metric, several=True)]


def update_parent_run(sweep: SweepConfig, parent_run_id: str, study: optuna.Study, finished: bool) -> list[str]:
    """Write the best trial (value, params, run id), or with several objectives the Pareto front, and the study
    figures to the parent; return the figures."""
    tracking = client(sweep)
    trials = study.get_trials(deepcopy=False)
    for state, count in count_trials(trials).by_state.items():
        tracking.log_metric(parent_run_id, f"trials/{state.name.lower()}", count)
    if sweep.objectives:
        figures = _log_pareto_front(tracking, parent_run_id, sweep, study, trials)
        _end_parent_run(tracking, parent_run_id, finished)
        return figures
    ranked = [t for t in rank_trials(trials, sweep.objective) if t.state == TrialState.COMPLETE]
    if ranked:
        best = ranked[0]
        tracking.log_metric(parent_run_id, "best_value", best.value)
        tracking.set_tag(parent_run_id, "best_trial_number", str(best.number))
        tracking.set_tag(parent_run_id, "best_run_id", best.user_attrs.get(CHILD_RUN_ATTR, ""))
        tracking.set_tag(parent_run_id, "best_params", json.dumps(best.params, sort_keys=True))
        tracking.log_dict(parent_run_id, {"number": best.number, "value": best.value, "params": best.params,
                                          "run_id": best.user_attrs.get(CHILD_RUN_ATTR)}, "best_trial.json")
    figures = _log_study_figures(tracking, parent_run_id, study, sweep.objective.metric) if ranked else []
    _end_parent_run(tracking, parent_run_id, finished)
    return figures


def _end_parent_run(tracking: MlflowClient, run_id: str, finished: bool) -> None:
    if finished:
        tracking.set_terminated(run_id, "FINISHED")
    else:
        tracking.update_run(run_id, status="RUNNING")
