"""Study storage shared by workers: a journal file on one host or a database for many, a lock, and heartbeats.

Heartbeats find dead workers: RDB storages record them natively and fail stale trials through
:func:`optuna.storages.fail_stale_trials`; the journal storage has no heartbeat, so a worker writes
the time into its running trial's system attrs and the others fail a trial whose time is older
than the grace period.  Either way the failed trial goes to
:class:`optuna.storages.RetryHeartbeatStaleTrialCallback`, which enqueues it again with the same params.

A :class:`optuna.Study` does not expose its storage, and a trial's storage id is not public either, so the
sweep keeps the storage it opened beside the study and looks ids up by trial number (:func:`trial_id`).
"""

from __future__ import annotations

import contextlib
import hashlib
import re
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import optuna
from optuna.storages import BaseStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock, JournalStorage
from optuna.trial import FrozenTrial, TrialState

from ddt_lightning.checks import ConfigError, first_line
from ddt_lightning.file_lock import exclusive_file_lock
from ddt_lightning.sweep.config import StorageSettings

JOURNAL_HEARTBEAT_ATTR = "ddt_sweep:heartbeat"
SCHEMA_LOCK_NAME = "ddt_sweep:optuna-schema"  # a database-wide lock's name, apart from any study's
DEFAULT_JOURNAL_FOLDER = "mlruns/optuna"


def is_database_url(url: str) -> bool:
    """Whether a storage string is an SQLAlchemy URL (``dialect://...``) rather than a journal file path."""
    return "://" in url


def storage_location(settings: StorageSettings, study_name: str) -> str:
    """The storage URL or journal path; by default one journal file per study under ``mlruns/optuna/``."""
    return settings.url or str(Path(DEFAULT_JOURNAL_FOLDER) / f"{study_name}.journal")


def absolute_location(url: str) -> str:
    """The location with a relative journal or SQLite file made absolute (against the current directory)."""
    # A trial's config parser changes the working directory for a moment, while heartbeats keep writing.
    if not is_database_url(url):
        return str(Path(url).absolute())
    match = re.fullmatch(r"(sqlite[^:]*:///)([^/].*)", url)
    if match and not match.group(2).startswith(":memory:"):
        return match.group(1) + str(Path(match.group(2)).absolute())
    return url


def describe_url(url: str) -> str:
    """The storage URL with any password hidden, for messages."""
    if not is_database_url(url):
        return url
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - a URL SQLAlchemy cannot parse is reported as given
        return url


def check_parallel_storage(url: str, workers: int) -> None:
    """Refuse SQLite for parallel workers: its file locking makes concurrent trials fail."""
    if workers > 1 and url.startswith("sqlite"):
        raise ConfigError(
            f"--storage must be a journal file or a server database for --workers {workers} but got {url!r}."
        )


def _engine_kwargs(url: str) -> dict | None:
    # A server that does not answer fails the connection in 10 s instead of the driver's minutes.
    return {"connect_args": {"connect_timeout": 10}} if url.startswith("postgresql") else None


def open_storage(settings: StorageSettings, study_name: str) -> BaseStorage:
    """Connect to the study storage (checking it is reachable) with heartbeats and retries of dead trials.

    Keep the returned object: heartbeats and stale-trial checks go through it, beside the study made on it.
    """
    url = absolute_location(storage_location(settings, study_name))
    retry = RetryHeartbeatStaleTrialCallback(max_retry=settings.max_retry)
    if not is_database_url(url):
        Path(url).parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(url, lock_obj=JournalFileOpenLock(url)))
    try:
        # Optuna creates its tables in a new database as it opens it, unguarded: workers started together on one
        # would each create them, and all but one fail (optuna#1092). One at a time, the later ones find them.
        # SQLite takes one worker only (check_parallel_storage), so it needs no lock.
        with contextlib.nullcontext() if url.startswith("sqlite") else storage_lock(url, SCHEMA_LOCK_NAME):
            return RDBStorage(
                url, engine_kwargs=_engine_kwargs(url), heartbeat_interval=settings.heartbeat_interval,
                grace_period=settings.grace_period, heartbeat_stale_trial_callback=retry,
            )
    except ConfigError:
        raise
    except Exception as error:  # noqa: BLE001 - any driver's connection error becomes one line
        reason = first_line(error)
        raise ConfigError(
            f"--storage must be a reachable database URL but got {describe_url(url)!r} ({reason[:200]})."
        ) from None


def trial_id(storage: BaseStorage, study_name: str, number: int) -> int:
    """The storage's id of trial ``number``, by which heartbeats and states are written."""
    return storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(study_name), number)


@contextlib.contextmanager
def study_lock(settings: StorageSettings, study_name: str) -> Iterator[None]:
    """Hold a storage-wide lock for ``study_name``: a file lock beside a journal, an advisory lock in the database.

    Workers take it to create the study and its MLflow parent run exactly once and to start a trial
    only while the budget allows.  Both kinds are released by the OS or the server when a worker dies.
    """
    with storage_lock(absolute_location(storage_location(settings, study_name)), study_name):
        yield


@contextlib.contextmanager
def storage_lock(url: str, name: str) -> Iterator[None]:
    """Hold the lock ``name`` of the storage at ``url`` (see :func:`study_lock`); a file lock for files."""
    if not is_database_url(url) or url.startswith("sqlite"):
        # One lock file per storage file: a file storage's writers are on one host, and few.
        lock_path = Path(url[len("sqlite:///"):] if url.startswith("sqlite:///") else url).with_suffix(".lock")
        with exclusive_file_lock(lock_path):
            yield
        return
    from sqlalchemy import create_engine, text
    from sqlalchemy.pool import NullPool

    key = int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "big", signed=True)
    # A connection of our own, opened for this lock only, so the lock never holds one of Optuna's pooled ones.
    engine = create_engine(url, poolclass=NullPool, **(_engine_kwargs(url) or {}))
    dialect = engine.dialect.name
    try:
        with engine.connect() as connection:
            if dialect == "postgresql":
                connection.execute(text("SELECT pg_advisory_lock(:key)"), {"key": key})
                release = text("SELECT pg_advisory_unlock(:key)")
            elif dialect in ("mysql", "mariadb"):
                connection.execute(text("SELECT GET_LOCK(:key, -1)"), {"key": f"ddt_sweep:{key}"})
                release = text("SELECT RELEASE_LOCK(:key)")
            else:
                raise ConfigError(
                    f"--storage must be PostgreSQL, MySQL, SQLite or a journal file but got {dialect!r}.")
            try:
                yield
            finally:
                connection.execute(release, {"key": key if dialect == "postgresql" else f"ddt_sweep:{key}"})
    finally:
        engine.dispose()


def record_heartbeat(storage: BaseStorage, trial_id: int) -> None:
    """Tell the storage this trial's worker is alive."""
    if isinstance(storage, RDBStorage):
        storage.record_heartbeat(trial_id)
    else:
        storage.set_trial_system_attr(trial_id, JOURNAL_HEARTBEAT_ATTR, time.time())


@contextlib.contextmanager
def heartbeat(storage: BaseStorage, trial_id: int, interval: float) -> Iterator[None]:
    """Record a heartbeat for ``trial_id`` every ``interval`` seconds while the block runs."""
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(interval):
            record_heartbeat(storage, trial_id)

    thread = threading.Thread(target=beat, name=f"heartbeat-{trial_id}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def fail_stale_trials(
    study: optuna.Study, storage: BaseStorage, settings: StorageSettings,
    on_failed: Callable[[FrozenTrial], None] | None = None,
) -> list[int]:
    """Fail the running trials whose worker stopped beating, enqueue their retries; return their numbers.

    ``storage`` is the one ``study`` was made on (:func:`open_storage`).
    """
    running = {t.number: t for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    if not running:
        return []
    if isinstance(storage, RDBStorage):
        optuna.storages.fail_stale_trials(study)
    else:
        retry = RetryHeartbeatStaleTrialCallback(max_retry=settings.max_retry)
        now = time.time()
        for number, trial in running.items():
            beat = trial.system_attrs.get(JOURNAL_HEARTBEAT_ATTR)
            if beat is not None and now - beat > settings.grace_period:
                stale_id = trial_id(storage, study.study_name, number)
                try:
                    stale = storage.set_trial_state_values(stale_id, TrialState.FAIL)
                except RuntimeError:  # finished meanwhile by its own (slow, not dead) worker
                    stale = False
                if stale:
                    retry(study, storage.get_trial(stale_id))
    failed = [t for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)) if t.number in running]
    for trial in failed:
        if on_failed is not None:
            on_failed(trial)
    return [t.number for t in failed]
