"""A sweep worker: join the study, then run trials until the study holds ``n_trials`` finished ones.

``n_trials`` counts the study's COMPLETE and PRUNED trials, whichever worker or earlier run made
them; FAIL trials do not count (a dead worker's trial is retried).  So rerunning a command resumes
the study, and raising ``--n-trials`` runs only the difference.
"""

from __future__ import annotations

import os
import socket
import time
from collections import Counter
from dataclasses import dataclass

import optuna
import torch
from optuna.trial import FrozenTrial, TrialState

from ddt_lightning.checks import ConfigError
from ddt_lightning.sweep.config import SweepConfig
from ddt_lightning.sweep.objective import run_trial
from ddt_lightning.sweep.runs import (
    CHILD_RUN_ATTR, PARENT_RUN_ATTR, client, create_parent_run, finish_child_run, update_parent_run,
)
from ddt_lightning.sweep.storage import (
    describe_url, fail_stale_trials, heartbeat, open_storage, record_heartbeat, storage_location, study_lock,
)

WORKER_ATTR = "worker"  # host:pid of the process that runs the trial
FINISHED_STATES = (TrialState.COMPLETE, TrialState.PRUNED)
# How often an idle worker looks again while other workers' trials run (one may die and need a retry).
POLL_SECONDS = 1.0


@dataclass
class Session:
    """A worker's open study and the MLflow parent run it logs under."""

    sweep: SweepConfig
    study: optuna.Study
    parent_run_id: str


def join_study(sweep: SweepConfig) -> Session:
    """Create or load the study and its parent run, each exactly once even when workers start together."""
    storage = open_storage(sweep.storage, sweep.study_name)
    with study_lock(storage, sweep.storage, sweep.study_name):
        study = optuna.create_study(
            storage=storage, study_name=sweep.study_name, direction=sweep.objective.direction,
            sampler=sweep.make_sampler(), pruner=sweep.make_pruner(), load_if_exists=True,
        )
        existing = study.direction.name.lower()
        if existing != sweep.objective.direction:
            raise ConfigError(f"objective.direction must be {existing!r} (the stored study's) "
                             f"but got {sweep.objective.direction!r}.")
        parent_run_id = study.user_attrs.get(PARENT_RUN_ATTR)
        if parent_run_id is None:
            url = describe_url(storage_location(sweep.storage, sweep.study_name))
            parent_run_id = create_parent_run(sweep, url)
            study.set_user_attr(PARENT_RUN_ATTR, parent_run_id)
    return Session(sweep, study, parent_run_id)


def count_trials(study: optuna.Study, states: tuple[TrialState, ...]) -> int:
    """Number of the study's trials in ``states``."""
    return len(study.get_trials(deepcopy=False, states=states))


def _mark_run_failed(session: Session, trial: FrozenTrial) -> None:
    run_id = trial.user_attrs.get(CHILD_RUN_ATTR)
    if run_id and client(session.sweep).get_run(run_id).info.status == "RUNNING":
        finish_child_run(session.sweep, run_id, TrialState.FAIL, None)


def _next_trial(session: Session) -> tuple[optuna.Trial | None, bool]:
    """Under the study lock: fail dead workers' trials, then start one if the budget allows.

    Returns ``(trial, done)``; ``trial`` is None when the budget is taken by running trials.
    """
    sweep, study = session.sweep, session.study
    with study_lock(study._storage, sweep.storage, sweep.study_name):
        fail_stale_trials(study, sweep.storage, on_failed=lambda t: _mark_run_failed(session, t))
        # One read of the trials for every count below: each get_trials is a storage query, made under the lock.
        states = Counter(trial.state for trial in study.get_trials(deepcopy=False))
        finished = sum(states[state] for state in FINISHED_STATES)
        if finished >= sweep.n_trials:
            return None, True
        if finished + states[TrialState.RUNNING] >= sweep.n_trials:
            return None, False
        # Every ask turns one trial from absent or WAITING into RUNNING, so this count numbers the asks.
        study.sampler = sweep.make_sampler(draw=states.total() - states[TrialState.WAITING])
        # ask() takes a WAITING retry of a failed trial first, else samples a new one.
        trial = study.ask()
        # Beat before releasing the lock: a retry inherits its dead original's last (stale) heartbeat.
        record_heartbeat(study._storage, trial._trial_id)
        trial.set_user_attr(WORKER_ATTR, f"{socket.gethostname()}:{os.getpid()}")
        return trial, False


def run_worker(sweep: SweepConfig, session: Session | None = None) -> Session:
    """Run trials until the study is done (or ``sweep.timeout`` seconds pass); return the session."""
    torch.set_num_threads(sweep.torch_threads)
    session = session or join_study(sweep)
    started = time.monotonic()
    while sweep.timeout is None or time.monotonic() - started < sweep.timeout:
        trial, done = _next_trial(session)
        if done:
            break
        if trial is None:
            time.sleep(POLL_SECONDS)
            continue
        state, value, error = TrialState.COMPLETE, None, None
        with heartbeat(session.study._storage, trial._trial_id, sweep.storage.heartbeat_interval):
            try:
                value = run_trial(trial, sweep, session.parent_run_id)
            except optuna.TrialPruned:
                state = TrialState.PRUNED
            except BaseException as exc:  # noqa: BLE001 - recorded as FAIL, then raised again below
                state, error = TrialState.FAIL, exc
        # Told after the heartbeat thread stops, so no beat lands on a finished trial.
        session.study.tell(trial, value, state=state)
        if error is not None:
            # A trial that raises is a bug or bad config, not a dead worker: stop rather than retry forever.
            raise error
    return session


def finish_study(session: Session) -> list[str]:
    """Update the parent run (best trial, figures; FINISHED once the budget is met); return the figures."""
    sweep, study = session.sweep, session.study
    with study_lock(study._storage, sweep.storage, sweep.study_name):
        finished = count_trials(study, FINISHED_STATES) >= sweep.n_trials
        return update_parent_run(sweep, session.parent_run_id, study, finished)
