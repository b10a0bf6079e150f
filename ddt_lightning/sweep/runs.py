"""MLflow runs of a sweep: one parent run per study, one child run per trial, written with ``MlflowClient``.

Runs are created through :class:`ddt_lightning.tracking.MLFlowLogger`, so a sweep's experiment gets
the same store and artifact folder as an ordinary fit.  Pruned trials end KILLED with the tag
``optuna.trial_state=PRUNED`` (MLflow has no PRUNED status); failed ones end FAILED.
"""

from __future__ import annotations

import json
import warnings
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import optuna  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402
from optuna.trial import FrozenTrial, TrialState  # noqa: E402

from ddt_lightning.sweep.config import SweepConfig  # noqa: E402
from ddt_lightning.tracking import MLFlowLogger  # noqa: E402

PARENT_RUN_ATTR = "mlflow_parent_run_id"
CHILD_RUN_ATTR = "mlflow_run_id"
TIE_BREAK_ATTR = "tie_break_value"
RUN_STATUS = {TrialState.COMPLETE: "FINISHED", TrialState.PRUNED: "KILLED", TrialState.FAIL: "FAILED"}
STUDY_FIGURES = {
    "optimization_history": optuna.visualization.matplotlib.plot_optimization_history,
    "param_importances": optuna.visualization.matplotlib.plot_param_importances,
    "parallel_coordinate": optuna.visualization.matplotlib.plot_parallel_coordinate,
    "slice": optuna.visualization.matplotlib.plot_slice,
}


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


def rank_trials(study: optuna.Study, sweep: SweepConfig) -> list[FrozenTrial]:
    """Complete trials best first by the objective, ties broken by the tie-break metric; then the rest by number."""
    sign = -1.0 if sweep.objective.direction == "maximize" else 1.0
    tie_sign = -1.0 if sweep.objective.tie_break_direction == "maximize" else 1.0

    def key(trial: FrozenTrial) -> tuple[float, float, int]:
        tie = trial.user_attrs.get(TIE_BREAK_ATTR)
        return sign * trial.value, tie_sign * tie if tie is not None else float("inf"), trial.number

    trials = study.get_trials(deepcopy=False)
    complete = sorted((t for t in trials if t.state == TrialState.COMPLETE), key=key)
    return complete + sorted((t for t in trials if t.state != TrialState.COMPLETE), key=lambda t: t.number)


def _log_study_figures(tracking: MlflowClient, run_id: str, study: optuna.Study) -> list[str]:
    logged = []
    for name, plot in STUDY_FIGURES.items():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the plots are marked experimental
                axes = plot(study)
        except (ValueError, RuntimeError, ZeroDivisionError) as error:
            # Importances need two complete trials with varied params; the others need one.
            warnings.warn(f"study figure {name} skipped: {error}", stacklevel=2)
            continue
        figure = (axes.flat[0] if hasattr(axes, "flat") else axes).figure
        tracking.log_figure(run_id, figure, f"figures/{name}.png")
        plt.close(figure)
        logged.append(name)
    return logged


def update_parent_run(sweep: SweepConfig, parent_run_id: str, study: optuna.Study, finished: bool) -> list[str]:
    """Write the best trial (value, params, run id) and the study figures to the parent; return the figures."""
    tracking = client(sweep)
    ranked = [t for t in rank_trials(study, sweep) if t.state == TrialState.COMPLETE]
    counts = {state.name.lower(): 0 for state in TrialState}
    for trial in study.get_trials(deepcopy=False):
        counts[trial.state.name.lower()] += 1
    for state, count in counts.items():
        tracking.log_metric(parent_run_id, f"trials/{state}", count)
    if ranked:
        best = ranked[0]
        tracking.log_metric(parent_run_id, "best_value", best.value)
        tracking.set_tag(parent_run_id, "best_trial_number", str(best.number))
        tracking.set_tag(parent_run_id, "best_run_id", best.user_attrs.get(CHILD_RUN_ATTR, ""))
        tracking.set_tag(parent_run_id, "best_params", json.dumps(best.params, sort_keys=True))
        tracking.log_dict(parent_run_id, {"number": best.number, "value": best.value, "params": best.params,
                                          "run_id": best.user_attrs.get(CHILD_RUN_ATTR)}, "best_trial.json")
    figures = _log_study_figures(tracking, parent_run_id, study) if ranked else []
    if finished:
        tracking.set_terminated(parent_run_id, "FINISHED")
    else:
        tracking.update_run(parent_run_id, status="RUNNING")
    return figures
