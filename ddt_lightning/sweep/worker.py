"""A sweep worker: join the study, then run trials until the study holds ``n_trials`` finished ones.

``n_trials`` counts the study's COMPLETE and PRUNED trials, whichever worker or earlier run made
them; FAIL trials do not count (a dead worker's trial is retried).  So rerunning a command resumes
the study, and raising ``--n-trials`` runs only the difference.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import optuna
import torch
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from ddt_lightning.checks import ConfigError
from ddt_lightning.sweep.config import SweepConfig
from ddt_lightning.sweep.objective import run_trial
from ddt_lightning.sweep.runs import (
    CHILD_RUN_ATTR, PARENT_RUN_ATTR, client, create_parent_run, finish_child_run, reopen_parent_run, update_parent_run,
)
from ddt_lightning.sweep.storage import (
    describe_url, fail_stale_trials, heartbeat, open_storage, record_heartbeat, storage_location, study_lock, trial_id,
)
from ddt_lightning.sweep.trials import count_trials

WORKER_ATTR = "worker"  # host:pid of the process that runs the trial
# How often an idle worker looks again while other workers' trials run (one may die and need a retry).
POLL_SECONDS = 1.0


@dataclass
class Session:
    """A worker's open study, the storage it was made on, and the MLflow parent run it logs under."""

    sweep: SweepConfig
    study: optuna.Study
    storage: BaseStorage
    parent_run_id: str


def join_study(sweep: SweepConfig) -> Session:
    """Create or load the study and its parent run, each exactly once even when workers start together."""
    storage = open_storage(sweep.storage, sweep.study_name)
    with study_lock(sweep.storage, sweep.study_name):
        study = optuna.create_study(
            storage=storage, study_name=sweep.study_name, directions=sweep.directions,
            sampler=sweep.make_sampler(), pruner=sweep.make_pruner(), load_if_exists=True,
        )
        existing = [direction.name.lower() for direction in study.directions]
        if existing != sweep.directions and len(existing) == len(sweep.directions) == 1:
            raise ConfigError(f"objective.direction must be {existing[0]!r} (the stored study's) "
                             f"but got {sweep.objective.direction!r}.")
        if existing != sweep.directions:
            raise ConfigError(f"objectives' directions must be the stored study's {existing} "
                             f"but got {sweep.directions}.")
        check_stored_space(sweep, study)
        parent_run_id = study.user_attrs.get(PARENT_RUN_ATTR)
        if parent_run_id is None:
            url = describe_url(storage_location(sweep.storage, sweep.study_name))
            parent_run_id = create_parent_run(sweep, url)
            study.set_user_attr(PARENT_RUN_ATTR, parent_run_id)
        else:
            reopen_parent_run(sweep, parent_run_id)  # a rerun goes on with a sweep that failed, or was stopped
    return Session(sweep, study, storage, parent_run_id)


def check_stored_space(sweep: SweepConfig, study: optuna.Study) -> None:
    """Fail in one line when a searched key's range or choices differ from those the study's trials were drawn from
    (Optuna refuses the change mid-trial, with a traceback); a key new to the study is fine."""
    stored: dict[str, optuna.distributions.BaseDistribution] = {}
    for trial in study.get_trials(deepcopy=False):
        stored.update(trial.distributions)
    for param in sweep.space:
        if param.key in stored and stored[param.key] != param.distribution():
            raise ConfigError(f"search_space[{param.key!r}] must be what study {sweep.study_name!r} searched, "
                              f"{stored[param.key]} (or name a new study with --study-name) but got "
                              f"{param.distribution()}.")


def _mark_run_failed(session: Session, trial: FrozenTrial) -> None:
    run_id = trial.user_attrs.get(CHILD_RUN_ATTR)
    if run_id and client(session.sweep).get_run(run_id).info.status == "RUNNING":
        finish_child_run(session.sweep, run_id, TrialState.FAIL, None)


def _next_trial(session: Session) -> tuple[optuna.Trial | None, bool]:
    """Under the study lock: fail dead workers' trials, then start one if the budget allows.

    Returns ``(trial, done)``; ``trial`` is None when the budget is taken by running trials.
    """
    sweep, study = session.sweep, session.study
    with study_lock(sweep.storage, sweep.study_name):
        fail_stale_trials(study, session.storage, sweep.storage, on_failed=lambda t: _mark_run_failed(session, t))
        # One read of the trials for every count below: each get_trials is a storage query, made under the lock.
        counts = count_trials(study.get_trials(deepcopy=False))
        if counts.finished >= sweep.n_trials:
            return None, True
        if counts.finished + counts[TrialState.RUNNING] >= sweep.n_trials:
            return None, False
        study.sampler = sweep.make_sampler(draw=counts.asked)
        # ask() takes a WAITING retry of a failed trial first, else samples a new one.
        trial = study.ask()
        # Beat before releasing the lock: a retry inherits its dead original's last (stale) heartbeat.
        record_heartbeat(session.storage, trial_id(session.storage, sweep.study_name, trial.number))
        trial.set_user_attr(WORKER_ATTR, f"{socket.gethostname()}:{os.getpid()}")
        return trial, False


def run_worker(
    sweep: SweepConfig, session: Session | None = None, report: Callable[[Session], None] | None = None,
) -> Session:
    """Run trials until the study is done (or ``sweep.timeout`` seconds pass); return the session.

    ``report`` is called after each of this worker's trials and while it waits for other workers' trials.
    """
    torch.set_num_threads(sweep.torch_threads)
    session = session or join_study(sweep)
    started = time.monotonic()
    while sweep.timeout is None or time.monotonic() - started < sweep.timeout:
        trial, done = _next_trial(session)
        if done:
            break
        if trial is None:
            if report is not None:
                report(session)
            time.sleep(POLL_SECONDS)
            continue
        state, value, error = TrialState.COMPLETE, None, None
        beat_id = trial_id(session.storage, sweep.study_name, trial.number)
        with heartbeat(session.storage, beat_id, sweep.storage.heartbeat_interval):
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
        if report is not None:
            report(session)
    return session


def finish_study(session: Session) -> list[str]:
    """Update the parent run (best trial, figures; FINISHED once the budget is met); return the figures."""
    sweep, study = session.sweep, session.study
    with study_lock(sweep.storage, sweep.study_name):
        finished = count_trials(study.get_trials(deepcopy=False)).finished >= sweep.n_trials
        return update_parent_run(sweep, session.parent_run_id, study, finished)
