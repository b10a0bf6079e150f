"""MLflow runs of a sweep: one parent run per study, one child run per trial, written with ``MlflowClient``.

Runs are created through :class:`ddt_lightning.tracking.MLFlowLogger`, so a sweep's experiment gets
the same store and artifact folder as an ordinary fit.  Pruned trials end KILLED with the tag
``optuna.trial_state=PRUNED`` (MLflow has no PRUNED status); failed ones end FAILED.
"""

from __future__ import annotations

import json
from typing import Any

import matplotlib.pyplot as plt
import optuna
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from ddt_lightning.sweep.config import SweepConfig
from ddt_lightning.sweep.figures import study_figures
from ddt_lightning.sweep.trials import count_trials, rank_trials
from ddt_lightning.tracking import MLFlowLogger

PARENT_RUN_ATTR = "mlflow_parent_run_id"
CHILD_RUN_ATTR = "mlflow_run_id"
RUN_STATUS = {TrialState.COMPLETE: "FINISHED", TrialState.PRUNED: "KILLED", TrialState.FAIL: "FAILED"}


def _new_run(sweep: SweepConfig, run_name: str, tags: dict[str, str]) -> str:
    logger = MLFlowLogger(experiment_name=sweep.experiment_name, run_name=run_name, tracking_uri=sweep.tracking_uri,
                          tags=tags)
    return logger.run_id


def client(sweep: SweepConfig) -> MlflowClient:
    """A client of the sweep's tracking store."""
    return MlflowClient(tracking_uri=sweep.tracking_uri)


def create_parent_run(sweep: SweepConfig, storage_url: str) -> str:
    """Start the study's parent run with the sweep file, study name and storage; return its id."""
    run_id = _new_run(sweep, sweep.study_name, {
        "optuna.study_name": sweep.study_name, "optuna.storage": storage_url, "ddt_sweep.role": "parent",
    })
    tracking = client(sweep)
    tracking.log_text(run_id, sweep.text, "sweep.yaml")
    tracking.log_param(run_id, "study_name", sweep.study_name)
    tracking.log_param(run_id, "objective", f"{sweep.objective.direction} {sweep.objective.metric}")
    return run_id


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


def finish_child_run(sweep: SweepConfig, run_id: str, state: TrialState, value: float | None) -> None:
    """Tag the child run with the trial's final state (and objective) and end it with the matching status."""
    tracking = client(sweep)
    tracking.set_tag(run_id, "optuna.trial_state", state.name)
    if value is not None:
        tracking.log_metric(run_id, "sweep/objective", value)
    tracking.set_terminated(run_id, RUN_STATUS.get(state, "FAILED"))


def _log_study_figures(tracking: MlflowClient, run_id: str, study: optuna.Study, metric: str) -> list[str]:
    logged = []
    for name, figure in study_figures(study, metric).items():
        tracking.log_figure(run_id, figure, f"figures/{name}.png")
        plt.close(figure)
        logged.append(name)
    return logged


def update_parent_run(sweep: SweepConfig, parent_run_id: str, study: optuna.Study, finished: bool) -> list[str]:
    """Write the best trial (value, params, run id) and the study figures to the parent; return the figures."""
    tracking = client(sweep)
    trials = study.get_trials(deepcopy=False)
    ranked = [t for t in rank_trials(trials, sweep.objective) if t.state == TrialState.COMPLETE]
    for state, count in count_trials(trials).by_state.items():
        tracking.log_metric(parent_run_id, f"trials/{state.name.lower()}", count)
    if ranked:
        best = ranked[0]
        tracking.log_metric(parent_run_id, "best_value", best.value)
        tracking.set_tag(parent_run_id, "best_trial_number", str(best.number))
        tracking.set_tag(parent_run_id, "best_run_id", best.user_attrs.get(CHILD_RUN_ATTR, ""))
        tracking.set_tag(parent_run_id, "best_params", json.dumps(best.params, sort_keys=True))
        tracking.log_dict(parent_run_id, {"number": best.number, "value": best.value, "params": best.params,
                                          "run_id": best.user_attrs.get(CHILD_RUN_ATTR)}, "best_trial.json")
    figures = _log_study_figures(tracking, parent_run_id, study, sweep.objective.metric) if ranked else []
    if finished:
        tracking.set_terminated(parent_run_id, "FINISHED")
    else:
        tracking.update_run(parent_run_id, status="RUNNING")
    return figures
