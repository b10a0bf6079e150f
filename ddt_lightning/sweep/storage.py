"""Study storage shared by workers: a journal file on one host or a database for many, a lock, and heartbeats.

Heartbeats find dead workers: RDB storages record them natively and fail stale trials through
:func:`optuna.storages.fail_stale_trials`; the journal storage has no heartbeat, so a worker writes
the time into its running trial's system attrs and the others fail a trial whose time is older
than the grace period.  Either way the failed trial goes to
:class:`optuna.storages.RetryHeartbeatStaleTrialCallback`, which enqueues it again with the same params.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import optuna
from optuna.storages import BaseStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock, JournalStorage
from optuna.trial import FrozenTrial, TrialState

from ddt_lightning.checks import ConfigError
from ddt_lightning.sweep.config import StorageSettings

JOURNAL_HEARTBEAT_ATTR = "ddt_sweep:heartbeat"
DEFAULT_JOURNAL_FOLDER = "mlruns/optuna"


def is_database_url(url: str) -> bool:
    """Whether a storage string is an SQLAlchemy URL (``dialect://...``) rather than a journal file path."""
    return "://" in url


def storage_location(settings: StorageSettings, study_name: str) -> str:
    """The storage URL or journal path; by default one journal file per study under ``mlruns/optuna/``."""
    return settings.url or str(Path(DEFAULT_JOURNAL_FOLDER) / f"{study_name}.journal")


def describe_url(url: str) -> str:
    """The storage URL with any password hidden, for messages."""
    if not is_database_url(url):
        return url
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - a URL SQLAlchemy cannot parse is reported as given
        return url


def database_backend(storage: BaseStorage) -> RDBStorage | None:
    """The RDB storage under Optuna's cache wrapper, or None for a journal storage."""
    backend = getattr(storage, "_backend", storage)
    return backend if isinstance(backend, RDBStorage) else None


def check_parallel_storage(url: str, workers: int) -> None:
    """Refuse SQLite for parallel workers: its file locking makes concurrent trials fail."""
    if workers > 1 and url.startswith("sqlite"):
        raise ConfigError(
            f"--storage must be a journal file or a server database for --workers {workers} but got {url!r}."
        )


def open_storage(settings: StorageSettings, study_name: str) -> BaseStorage:
    """Connect to the study storage (checking it is reachable) with heartbeats and retries of dead trials."""
    url = storage_location(settings, study_name)
    retry = RetryHeartbeatStaleTrialCallback(max_retry=settings.max_retry)
    if not is_database_url(url):
        Path(url).parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(url, lock_obj=JournalFileOpenLock(url)))
    engine_kwargs = {"connect_args": {"connect_timeout": 10}} if url.startswith("postgresql") else None
    try:
        return RDBStorage(
            url, engine_kwargs=engine_kwargs, heartbeat_interval=settings.heartbeat_interval,
            grace_period=settings.grace_period, heartbeat_stale_trial_callback=retry,
        )
    except Exception as error:  # noqa: BLE001 - any driver's connection error becomes one line
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ConfigError(
            f"--storage must be a reachable database URL but got {describe_url(url)!r} ({reason[:200]})."
        ) from None


@contextlib.contextmanager
def study_lock(storage: BaseStorage, settings: StorageSettings, study_name: str) -> Iterator[None]:
    """Hold a storage-wide lock for ``study_name``: a file lock beside a journal, an advisory lock in PostgreSQL.

    Workers take it to create the study and its MLflow parent run exactly once and to start a trial
    only while the budget allows.  Both kinds are released by the OS or the server when a worker dies.
    """
    url = storage_location(settings, study_name)
    if not is_database_url(url) or url.startswith("sqlite"):
        lock_path = Path(url[len("sqlite:///"):] if url.startswith("sqlite:///") else url).with_suffix(".lock")
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        with open(lock_path, "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)
        return
    database = database_backend(storage)
    assert database is not None, "a database URL opens an RDB storage"
    from sqlalchemy import text

    key = int.from_bytes(hashlib.sha256(study_name.encode()).digest()[:8], "big", signed=True)
    dialect = database.engine.dialect.name
    with database.engine.connect() as connection:
        if dialect == "postgresql":
            connection.execute(text("SELECT pg_advisory_lock(:key)"), {"key": key})
            release = text("SELECT pg_advisory_unlock(:key)")
        elif dialect in ("mysql", "mariadb"):
            connection.execute(text("SELECT GET_LOCK(:key, -1)"), {"key": f"ddt_sweep:{key}"})
            release = text("SELECT RELEASE_LOCK(:key)")
        else:
            raise ConfigError(f"--storage must be PostgreSQL, MySQL, SQLite or a journal file but got {dialect!r}.")
        try:
            yield
        finally:
            connection.execute(release, {"key": key if dialect == "postgresql" else f"ddt_sweep:{key}"})


def record_heartbeat(storage: BaseStorage, trial_id: int) -> None:
    """Tell the storage this trial's worker is alive."""
    database = database_backend(storage)
    if database is not None:
        database.record_heartbeat(trial_id)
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
    study: optuna.Study, settings: StorageSettings, on_failed: Callable[[FrozenTrial], None] | None = None,
) -> list[int]:
    """Fail the running trials whose worker stopped beating, enqueue their retries; return their numbers."""
    running = {t._trial_id: t for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    if not running:
        return []
    storage = study._storage
    if database_backend(storage) is not None:
        optuna.storages.fail_stale_trials(study)
    else:
        retry = RetryHeartbeatStaleTrialCallback(max_retry=settings.max_retry)
        now = time.time()
        for trial_id, trial in running.items():
            beat = trial.system_attrs.get(JOURNAL_HEARTBEAT_ATTR)
            if beat is not None and now - beat > settings.grace_period:
                try:
                    stale = storage.set_trial_state_values(trial_id, TrialState.FAIL)
                except RuntimeError:  # finished meanwhile by its own (slow, not dead) worker
                    stale = False
                if stale:
                    retry(study, storage.get_trial(trial_id))
    failed = [t for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)) if t._trial_id in running]
    for trial in failed:
        if on_failed is not None:
            on_failed(trial)
    return [t.number for t in failed]
