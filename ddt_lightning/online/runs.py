"""MLflow runs of an ``online`` call: one parent run per call, one child run per round.

The parent holds the settings, the config, the round folder (a tag) and the curves against the number of labels
(step = labels so far): held-out preference accuracy, EPIC to the true reward and the round policy's true return.
A child holds its round's fit metrics, its label counts, the round file and the round's reward checkpoint.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from mlflow.entities import Metric

from ddt_lightning.checks import require
from ddt_lightning.policy.runs import (
    PARENT_TAG, Parent, close_run, log_metrics, log_params, new_run, parent_to_resume, settings_artifact, start_parent,
)
from ddt_lightning.tracking import retry_locked, tracking_client

ROLE_TAG = "ddt_online.role"  # "parent" or "round"
ROUND_TAG = "ddt_online.round"
FOLDER_TAG = "ddt_online.folder"
SETTINGS_ARTIFACT = settings_artifact("online")
DEFAULT_EXPERIMENT = "online"


def create_parent(tracking_uri: str, experiment: str, settings: dict[str, Any], params: dict[str, Any],
                  config_text: str) -> Parent:
    """Start the online call's parent run with its settings (``online/settings.json``), config and params."""
    return start_parent(tracking_uri, experiment, "online", ROLE_TAG, {}, settings, params, config_text)


def set_folder(parent: Parent, folder: Path) -> None:
    """Record where the parent's round files are (a resume reads them back)."""
    retry_locked(lambda: parent.client.set_tag(parent.run_id, FOLDER_TAG, str(folder.resolve())))


def resume_parent(tracking_uri: str, run_id: str, settings: dict[str, Any]) -> tuple[Parent, Path]:
    """The parent run ``run_id`` and its round folder, once its settings are checked to be this call's."""
    run = parent_to_resume(tracking_uri, run_id, ROLE_TAG, "online", settings)
    folder = Path(run.data.tags.get(FOLDER_TAG, ""))
    require(folder.is_dir(), "--resume", f"a parent run whose round folder is still there ({folder})", run_id)
    client = tracking_client(tracking_uri)
    retry_locked(lambda: client.update_run(run_id, status="RUNNING"))
    return Parent(run_id, client.get_experiment(run.info.experiment_id).name, tracking_uri), folder


def round_runs(parent: Parent) -> dict[int, Any]:
    """The parent's child runs by round; any left RUNNING by a call that died is marked FAILED (it is redone)."""
    client = parent.client
    experiment = client.get_experiment_by_name(parent.experiment)
    runs = client.search_runs([experiment.experiment_id], f"tags.`{PARENT_TAG}` = '{parent.run_id}'")
    found = {}
    for run in runs:
        if run.data.tags.get(ROLE_TAG) != "round":
            continue
        if run.info.status == "RUNNING":
            close_run(client, run.info.run_id, "FAILED")
        elif run.info.status == "FINISHED":
            found[int(run.data.tags[ROUND_TAG])] = run
    return found


def create_round(parent: Parent, round_index: int, params: dict[str, Any]) -> str:
    """Start round ``round_index``'s child run under the parent."""
    run_id = new_run(parent.tracking_uri, parent.experiment, f"round-{round_index}", {
        PARENT_TAG: parent.run_id, ROLE_TAG: "round", ROUND_TAG: str(round_index)})
    log_params(parent.client, run_id, {"round": round_index, **params})
    return run_id


def finish_round(parent: Parent, run_id: str, metrics: dict[str, float], artifacts: list[Path]) -> None:
    """Log the round's metrics and files, then end its run FINISHED."""
    client = parent.client
    log_metrics(client, run_id, metrics)
    for path in artifacts:
        retry_locked(lambda path=path: client.log_artifact(run_id, str(path), "round"))
    close_run(client, run_id, "FINISHED")


def log_curves(parent: Parent, labels: int, metrics: dict[str, float]) -> None:
    """The parent's curve points at step = the number of labels so far."""
    stamp = int(time.time() * 1000)
    batch = [Metric(key, float(value), stamp, labels) for key, value in metrics.items()]
    if batch:
        retry_locked(lambda: parent.client.log_batch(parent.run_id, metrics=batch))
