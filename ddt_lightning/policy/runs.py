"""MLflow runs of a ``policy`` call: one parent run per call, one child run per (variant, seed).

The parent is tagged with the reward it judges (run id and checkpoint) and holds the settings, the aggregates,
``policy/results.json`` and the figures. A child holds its learning curve (step = timesteps), its evaluation
metrics, ``policy/result.json`` and the policy zip. Every run ends FINISHED, FAILED or KILLED, never RUNNING.
All writes here come from the launcher process; workers write only their learning curves.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow.artifacts
from mlflow.entities import Metric, Param, Run
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from ddt_lightning.checks import ConfigError, require
from ddt_lightning.entry import INTERRUPTED
from ddt_lightning.interrupt import DeferredInterrupt
from ddt_lightning.tracking import close_run, ended_on_error, retry_locked, run_being_started, tracking_client
from ddt_lightning.policy.results import RunResult

ROLE_TAG = "ddt_policy.role"  # "parent" or "run"
VARIANT_TAG = "ddt_policy.variant"
SEED_TAG = "ddt_policy.seed"
REWARD_RUN_TAG = "ddt_policy.reward_run_id"
REWARD_CHECKPOINT_TAG = "ddt_policy.reward_checkpoint"
MLP_CHECKPOINT_TAG = "ddt_policy.mlp_checkpoint"
PARENT_TAG = "mlflow.parentRunId"
RESULTS_ARTIFACT = "policy/results.json"
RESULT_ARTIFACT = "policy/result.json"
DEFAULT_EXPERIMENT = "policy"


def settings_artifact(command: str) -> str:
    """The artifact path of a ``command`` parent run's settings, which ``--resume`` compares with its own."""
    return f"{command}/settings.json"


@dataclass(frozen=True)
class Parent:
    """The parent run of a call: its id, its experiment and the store."""

    run_id: str
    experiment: str
    tracking_uri: str

    @property
    def client(self) -> MlflowClient:
        """A client of the store."""
        return tracking_client(self.tracking_uri)


def new_run(tracking_uri: str, experiment: str, run_name: str | None, tags: dict[str, str]) -> str:
    """Start a run through the project's MLFlowLogger (its store, artifact folder and experiment kind)."""
    from ddt_lightning.tracking import MLFlowLogger

    return MLFlowLogger(experiment_name=experiment, run_name=run_name, tracking_uri=tracking_uri, tags=tags).run_id


def reward_experiment(client: MlflowClient, reward_run_id: str | None) -> str | None:
    """The experiment of the reward's own run, when that run is in this store."""
    if reward_run_id is None:
        return None
    try:
        return client.get_experiment(client.get_run(reward_run_id).info.experiment_id).name
    except MlflowException:
        return None


def experiment_name(configured: str | None, client: MlflowClient, reward_run_id: str | None,
                    kind: str = DEFAULT_EXPERIMENT) -> str:
    """The configured experiment, else ``<reward experiment>-<kind>``, else ``kind`` (``policy``, ``distill``)."""
    if configured:
        return configured
    found = reward_experiment(client, reward_run_id)
    return f"{found}-{kind}" if found else kind


def reward_tags(reward_run_id: str | None, checkpoint: str, mlp_checkpoint: str | None) -> dict[str, str]:
    """The tags that say which reward (and MLP reward) a parent run judges."""
    # Absolute paths: the same file named from another folder is the same reward.
    tags = {REWARD_RUN_TAG: reward_run_id or "", REWARD_CHECKPOINT_TAG: str(Path(checkpoint).resolve())}
    if mlp_checkpoint:
        tags[MLP_CHECKPOINT_TAG] = str(Path(mlp_checkpoint).resolve())
    return tags


def start_parent(tracking_uri: str, experiment: str, command: str, role_tag: str, tags: dict[str, str],
                 settings: dict[str, Any], params: dict[str, Any], config_text: str) -> Parent:
    """Start a ``command`` call's parent run with its settings (``<command>/settings.json``), config and params."""
    run_id = new_run(tracking_uri, experiment, None, {role_tag: "parent", **tags})
    client = tracking_client(tracking_uri)
    with run_being_started(client, run_id):
        retry_locked(lambda: client.log_dict(run_id, settings, settings_artifact(command)))
        retry_locked(lambda: client.log_text(run_id, config_text, f"{command}/config.yaml"))
        log_params(client, run_id, params)
    return Parent(run_id, experiment, tracking_uri)


def create_parent(tracking_uri: str, experiment: str, settings: dict[str, Any], tags: dict[str, str],
                  params: dict[str, Any], config_text: str) -> Parent:
    """Start the policy call's parent run, tagged with the reward it judges."""
    return start_parent(tracking_uri, experiment, "policy", ROLE_TAG, tags, settings, params, config_text)


def log_params(client: MlflowClient, run_id: str, params: dict[str, Any]) -> None:
    """Log ``params`` in one batch (one store write, not one per param)."""
    batch = [Param(key, str(value)) for key, value in params.items()]
    if batch:
        retry_locked(lambda: client.log_batch(run_id, params=batch))


def setting_differences(stored: Any, current: Any, prefix: str = "") -> list[str]:
    """Each setting that differs between a stored and a current settings dict, as ``key (stored there, here)``."""
    if isinstance(stored, dict) and isinstance(current, dict):
        if "class_path" in stored and stored.get("class_path") != current.get("class_path"):
            # Another class: its own init_args differ as a matter of course, so the class alone is the difference.
            return setting_differences(stored.get("class_path"), current.get("class_path"), f"{prefix}class_path.")
        found = []
        for key in sorted(set(stored) | set(current)):
            found += setting_differences(stored.get(key), current.get(key), f"{prefix}{key}.")
        return found
    return [] if stored == current else [f"{prefix.rstrip('.')} ({stored!r} there, {current!r} here)"]


def parent_to_resume(tracking_uri: str, run_id: str, role_tag: str, command: str, settings: dict[str, Any]) -> Run:
    """The ``--resume`` run: a parent run of ``command`` (its ``role_tag`` is ``parent``) with these settings.

    Raises:
        ConfigError: for a run the store does not hold, another command's run, or other settings.
    """
    client = tracking_client(tracking_uri)
    article = "an" if command[0] in "aeiou" else "a"
    try:
        run = client.get_run(run_id)
    except MlflowException:
        raise ConfigError(f"--resume must be the run id of {article} {command} parent run in {tracking_uri} "
                          f"but got {run_id!r}.") from None
    require(run.data.tags.get(role_tag) == "parent", "--resume", f"the run id of {article} {command} parent run",
            run_id)
    stored = mlflow.artifacts.load_dict(f"{run.info.artifact_uri}/{settings_artifact(command)}")
    differences = setting_differences(stored, settings)
    require(not differences, "--resume", f"a parent run with these settings ({'; '.join(differences)} differ)",
            run_id)
    return run


def run_under_parent(parent: Parent, body: Callable[[DeferredInterrupt], int], interrupted: str) -> int:
    """``body(interrupt)``'s status, the parent run ended KILLED on Ctrl-C (printing ``interrupted``, status 130)
    or FAILED on an error; ``body`` ends it FINISHED itself."""
    try:
        with ended_on_error(parent.client, parent.run_id), DeferredInterrupt() as interrupt:
            return body(interrupt)
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return INTERRUPTED


def resume_parent(tracking_uri: str, run_id: str, settings: dict[str, Any], tags: dict[str, str],
                  planned: set[tuple[str, int]], experiment: str | None = None) -> Parent:
    """The parent run ``run_id`` to resume, once its reward and settings are checked to be this call's, its
    finished runs are all among the ``(variant, seed)`` runs this call plans, and its experiment is ``experiment``
    (when one is configured)."""
    client = tracking_client(tracking_uri)
    run = parent_to_resume(tracking_uri, run_id, ROLE_TAG, "policy", settings)
    parent = Parent(run_id, client.get_experiment(run.info.experiment_id).name, tracking_uri)
    # The parent stays where it is: a resume cannot move it, so another experiment asked for is refused.
    # The experiment comes from the flag or from the config's tracking section: the message names both.
    require(experiment is None or experiment == parent.experiment, "--experiment (or the config's tracking.experiment)",
            f"left out or the resumed parent's own ({parent.experiment!r}) with --resume", experiment)
    finished = {(child.data.tags[VARIANT_TAG], int(child.data.tags[SEED_TAG])) for child in child_runs(parent)
                if child.info.status == "FINISHED"}
    # Seeds and variants may grow on a resume; fewer would leave finished runs out of the results.
    dropped = ", ".join(f"{variant}-seed{seed}" for variant, seed in sorted(finished - planned))
    require(not dropped, "--resume", f"a call whose --seeds and --variants keep every run that finished there "
            f"({dropped} would be left out)", run_id)
    for tag, value in tags.items():
        stored = run.data.tags.get(tag, "")
        # A resume may add the mlp variant to a call that had none.
        if tag == MLP_CHECKPOINT_TAG and not stored:
            continue
        # One run's checkpoint, read from its local folder once and from its downloaded artifact the other time.
        same_run = tags[REWARD_RUN_TAG] and run.data.tags.get(REWARD_RUN_TAG) == tags[REWARD_RUN_TAG]
        if tag == REWARD_CHECKPOINT_TAG and same_run and Path(stored).name == Path(value).name:
            continue
        require(stored == value, "--resume", f"a parent run of this reward ({tag} {stored!r} there, {value!r} here)",
                run_id)
    for tag, value in tags.items():
        if tag not in run.data.tags:
            retry_locked(lambda tag=tag, value=value: client.set_tag(run_id, tag, value))
    retry_locked(lambda: client.update_run(run_id, status="RUNNING"))
    return parent


def child_runs(parent: Parent) -> list[Run]:
    """The parent's child runs, oldest first."""
    client = parent.client
    experiment = client.get_experiment_by_name(parent.experiment)
    runs = client.search_runs([experiment.experiment_id], f"tags.`{PARENT_TAG}` = '{parent.run_id}'",
                              order_by=["attributes.start_time ASC"])
    return [run for run in runs if run.data.tags.get(ROLE_TAG) == "run"]


def finished_results(parent: Parent) -> dict[tuple[str, int], RunResult]:
    """The results of the parent's FINISHED children by ``(variant, seed)``; any child left RUNNING by a call that
    died is marked FAILED (this call reruns it)."""
    results = {}
    for run in child_runs(parent):
        key = (run.data.tags[VARIANT_TAG], int(run.data.tags[SEED_TAG]))
        if run.info.status == "FINISHED":
            values = mlflow.artifacts.load_dict(f"{run.info.artifact_uri}/{RESULT_ARTIFACT}")
            results[key] = RunResult.from_dict(values)
        elif run.info.status == "RUNNING":
            close_run(parent.client, run.info.run_id, "FAILED")
    return results


def create_child(parent: Parent, variant: str, seed: int, params: dict[str, Any]) -> str:
    """Start the child run of ``(variant, seed)`` under the parent, with the run's params."""
    run_id = new_run(parent.tracking_uri, parent.experiment, f"{variant}-seed{seed}", {
        PARENT_TAG: parent.run_id, ROLE_TAG: "run", VARIANT_TAG: variant, SEED_TAG: str(seed),
    })
    log_params(parent.client, run_id, {"variant": variant, "seed": seed, **params})
    return run_id


def finish_child(parent: Parent, result: RunResult) -> None:
    """Log a child's evaluation, result and policy zip, then end it FINISHED."""
    client = parent.client
    log_metrics(client, result.run_id, {**result.evaluation.metrics(), "time/run_seconds": result.seconds,
                                        "time/env_steps_per_s": result.env_steps_per_s})
    retry_locked(lambda: client.log_dict(result.run_id, result.to_dict(), RESULT_ARTIFACT))
    if result.policy_path:
        retry_locked(lambda: client.log_artifact(result.run_id, result.policy_path, "policy"))
    close_run(client, result.run_id, "FINISHED")


def log_metrics(client: MlflowClient, run_id: str, metrics: dict[str, float]) -> None:
    """Log ``metrics`` at step 0 in one batch."""
    stamp = int(time.time() * 1000)
    batch = [Metric(key, float(value), stamp, 0) for key, value in metrics.items()]
    if batch:
        retry_locked(lambda: client.log_batch(run_id, metrics=batch))


def log_results(parent: Parent, results: dict[str, Any], metrics: dict[str, float], figures: dict[str, Any],
                texts: dict[str, str] | None = None) -> None:
    """Log the parent's aggregate metrics, ``policy/results.json``, figures (``name -> Figure``, as
    ``figures/<name>.png``) and text files (``artifact path -> text``)."""
    client = parent.client
    log_metrics(client, parent.run_id, metrics)
    retry_locked(lambda: client.log_text(parent.run_id, json.dumps(results, indent=1), RESULTS_ARTIFACT))
    for path, text in (texts or {}).items():
        retry_locked(lambda path=path, text=text: client.log_text(parent.run_id, text, path))
    for name, figure in figures.items():
        retry_locked(lambda name=name, figure=figure: client.log_figure(parent.run_id, figure, f"figures/{name}.png"))
