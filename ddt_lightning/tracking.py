"""MLflow tracking: a logger with an explicit store and a config-saving callback that works with it."""

from __future__ import annotations

import contextlib
import http.client
import os
import secrets
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal, TypeVar

from lightning.pytorch import LightningModule, Trainer
from mlflow import MlflowClient
from mlflow.exceptions import MlflowException
from lightning.pytorch.cli import SaveConfigCallback
from lightning.pytorch.loggers import MLFlowLogger as _LightningMLFlowLogger

from ddt_lightning.checks import ConfigError
from ddt_lightning.file_lock import exclusive_file_lock

DEFAULT_TRACKING_URI = "sqlite:///mlruns/mlflow.db"
DEFAULT_ARTIFACT_ROOT = "mlruns"
# Tries at one MLflow write while a local SQLite store is locked by another process (a sweep or policy worker).
WRITE_ATTEMPTS = 10
# MLflow's record of what an experiment is for (GenAI development or model training).
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"


T = TypeVar("T")
# MLflow draws a progress bar for every artifact it reads back, even a tiny local file; it reads this documented
# switch from the environment at each download.
ARTIFACT_BARS = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"


@contextlib.contextmanager
def no_artifact_download_bars() -> Iterator[None]:
    """Within the block, MLflow's artifact download bars are off, unless the user set the switch."""
    if ARTIFACT_BARS in os.environ:
        yield
        return
    os.environ[ARTIFACT_BARS] = "false"
    try:
        yield
    finally:
        os.environ.pop(ARTIFACT_BARS, None)


def retry_locked(write: Callable[[], T], attempts: int = WRITE_ATTEMPTS, wait_s: float = 0.5) -> T:
    """``write()``, tried again while a local SQLite store answers "database is locked"."""
    for attempt in range(attempts):
        try:
            return write()
        except MlflowException as error:
            if "database is locked" not in str(error) or attempt == attempts - 1:
                raise
            time.sleep(wait_s * (attempt + 1))
    raise AssertionError("unreachable")


def close_run(client: MlflowClient, run_id: str, status: str) -> None:
    """End a run with ``status`` (FINISHED, FAILED or KILLED), waiting out a locked SQLite store."""
    retry_locked(lambda: client.set_terminated(run_id, status))


@contextlib.contextmanager
def ended_on_error(client: MlflowClient, run_id: str) -> Iterator[None]:
    """End run ``run_id`` KILLED when the block is interrupted (Ctrl-C) and FAILED when it raises, then re-raise."""
    try:
        yield
    except KeyboardInterrupt:
        close_run(client, run_id, "KILLED")
        raise
    except BaseException:
        close_run(client, run_id, "FAILED")
        raise


@contextlib.contextmanager
def run_being_started(client: MlflowClient, run_id: str) -> Iterator[None]:
    """While a new run's first settings are logged: a Ctrl-C waits for the write under way, then ends the run
    KILLED; an error ends it FAILED. Either way it is not left RUNNING before the command's own handling begins."""
    from ddt_lightning.interrupt import DeferredInterrupt

    with DeferredInterrupt() as interrupt, ended_on_error(client, run_id):
        yield
        interrupt.check()


def sqlite_database(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` tracking URI (``None`` for any other store)."""
    return Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None


def store_uri(uri: str) -> str:
    """The URI handed to MLflow: a relative ``sqlite:///`` path made absolute, any other URI as it is.

    MLflow keeps one store per URI string in a process, so a process that changed folder (a notebook's
    ``os.chdir``) would otherwise keep reading the first folder's database under the same relative URI.
    """
    database = sqlite_database(uri)
    if database is None or database.is_absolute() or str(database) == ":memory:":
        return uri
    return f"sqlite:///{database.resolve()}"


def missing_sqlite_store(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI when there is none yet (``None`` when it exists, or for another
    store): a command that only reads runs must not open it, since ``MlflowClient`` would create it empty."""
    database = sqlite_database(uri)
    return database if database is not None and not database.is_file() else None


def store_creation_lock(uri: str) -> contextlib.AbstractContextManager[None]:
    """For a local SQLite store, an exclusive lock on ``<database>.store-lock`` beside it; for any other, none.

    A store that exists in a folder this user cannot write (a shared ``mlruns/``) is only read, and gets none.
    """
    database = sqlite_database(uri)
    if database is None or (database.is_file() and not os.access(database.parent, os.W_OK)):
        return contextlib.nullcontext()
    # Not ".lock": a sweep's study lock is its storage path with that suffix, and the sweep takes both locks at once
    # (flock does not nest in one process), so the two must never be one file.
    return exclusive_file_lock(database.with_name(database.name + ".store-lock"))


def tracking_client(uri: str) -> MlflowClient:
    """An ``MlflowClient`` of ``uri``, built under :func:`store_creation_lock`: building one opens (or creates) the
    store, so processes building the first clients of a new store at once would race in its migrations."""
    with store_creation_lock(uri):
        return MlflowClient(tracking_uri=store_uri(uri))


def resolve_tracking_uri(tracking_uri: str | None) -> str:
    """``MLFLOW_TRACKING_URI`` if set, else the configured URI, else the SQLite store under ``mlruns/``."""
    return os.environ.get("MLFLOW_TRACKING_URI") or tracking_uri or DEFAULT_TRACKING_URI


# The schemes of MLflow's own stores (a database scheme may name its driver: postgresql+psycopg); any other must be a
# plugin's, and is checked by building a client.
KNOWN_STORE_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql", "http", "https", "databricks", "databricks-uc", "uc")


def check_tracking_server(uri: str, timeout_s: float = 5.0, flag: str = "--tracking-uri") -> None:
    """Fail at start-up, in one line naming the URI, on a file store, a scheme no MLflow store has, or an HTTP tracking
    server that does not answer; ``flag`` is how the caller names another store."""
    scheme = urllib.parse.urlparse(uri).scheme
    # MLflow 3.13+ refuses a folder as its store, deep inside its client and with a traceback, unless told otherwise.
    if scheme in ("", "file") and os.environ.get("MLFLOW_ALLOW_FILE_STORE", "").lower() != "true":
        raise ConfigError(f"tracking_uri must be a database or server store such as {DEFAULT_TRACKING_URI} "
                          f"(MLflow refuses a folder) but got {uri!r}.")
    if scheme.split("+")[0] not in KNOWN_STORE_SCHEMES:
        # A plugin's scheme builds a client; one that no store answers is refused there, deep in a command, with a
        # traceback (MLflow's registry says so first).
        try:
            MlflowClient(tracking_uri=uri)
        except MlflowException:
            raise ConfigError(f"tracking_uri must be a store URI that MLflow knows, such as {DEFAULT_TRACKING_URI}, "
                              f"postgresql://... or http://host:port, but got {uri!r}.") from None
    if scheme not in ("http", "https"):
        return
    try:
        with urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=timeout_s) as response:
            response.read()
    except (urllib.error.URLError, OSError) as error:
        reason = getattr(error, "reason", error)
        raise ConfigError(
            f"tracking_uri must be a reachable MLflow tracking server but got {uri!r} ({reason}); "
            f"start the server or name another store ({flag}, or MLFLOW_TRACKING_URI)."
        ) from None
    check_host_allowed(uri, timeout_s)


def check_host_allowed(uri: str, timeout_s: float = 5.0) -> None:
    """Fail in one line when a tracking server refuses the Host this URI sends (``mlflow server --allowed-hosts``)."""
    # /health answers any Host, but the API refuses one the server does not list (it allows only localhost and
    # private addresses by default), and MLflow's client then fails deep inside, with a traceback.
    try:
        with urllib.request.urlopen(f"{uri.rstrip('/')}/api/2.0/mlflow/experiments/search?max_results=1",
                                    timeout=timeout_s) as response:
            response.read()
    except urllib.error.HTTPError as error:
        if error.code == 403 and b"Invalid Host header" in error.read():
            host = host_header(uri)
            raise ConfigError(f"tracking_uri must be a server that accepts the host {host!r} but got {uri!r} "
                              f"(it refused it: start it with --allowed-hosts listing {host!r}, or the Host a proxy "
                              "in front of it sends).") from None
    except (urllib.error.URLError, OSError, http.client.HTTPException):
        pass  # anything else (a login the server asks for, say) is MLflow's to report, with its own advice


def url_host(host: str) -> str:
    """``host`` as a URL writes it: an IPv6 address in brackets."""
    return f"[{host}]" if ":" in host else host


def host_header(uri: str) -> str:
    """The Host header a request to ``uri`` sends: its host name, and its port unless the scheme's default."""
    parsed = urllib.parse.urlparse(uri)
    host = url_host(parsed.hostname or "")
    default = {"http": 80, "https": 443}.get(parsed.scheme)
    return host if parsed.port in (None, default) else f"{host}:{parsed.port}"


def ensure_experiment_kind(client: MlflowClient, experiment_id: str) -> None:
    """Tag the experiment ``mlflow.experimentKind = custom_model_development`` unless it already has a kind."""
    # A kind already set (by a user, on a shared server) is theirs to keep.
    if EXPERIMENT_KIND_TAG not in client.get_experiment(experiment_id).tags:
        client.set_experiment_tag(experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)


def experiment_ui_url(ui_url: str, experiment_id: str) -> str:
    """The link to an experiment's runs table in model-training mode, on the MLflow UI served at ``ui_url``."""
    # MLflow 3.18's UI takes its mode from the link, else from the browser's last choice (GenAI at first), and not
    # from the experiment's kind tag; a link without the mode opens on the GenAI trace onboarding.
    return f"{ui_url.rstrip('/')}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"


class MLFlowLogger(_LightningMLFlowLogger):
    """Lightning's MLFlowLogger, never falling back to the legacy ``./mlruns`` file store.

    The URI is resolved when the logger is built (not when Lightning is imported):
    ``MLFLOW_TRACKING_URI`` wins over ``tracking_uri``, which defaults to
    ``sqlite:///mlruns/mlflow.db``.  For a local SQLite store the database folder is
    created, and new experiments keep their artifacts under ``artifact_location``
    (default ``mlruns/``, made absolute so runs from any folder land in one place).
    The experiment it creates or logs to is tagged as model training (:func:`ensure_experiment_kind`).
    """

    def __init__(
        self,
        experiment_name: str = "ddt_lightning",
        run_name: str | None = None,
        tracking_uri: str | None = DEFAULT_TRACKING_URI,
        tags: dict[str, Any] | None = None,
        log_model: Literal[True, False, "all"] = True,
        prefix: str = "",
        artifact_location: str | None = None,
        run_id: str | None = None,
    ) -> None:
        uri = resolve_tracking_uri(tracking_uri)
        check_tracking_server(uri, flag="--trainer.logger.init_args.tracking_uri")
        if run_name is None and run_id is None:
            # MLflow names runs with the global `random`, which seed_everything has just seeded:
            # every run with the same seed would get the same name.  A clock-based name stays unique.
            run_name = f"{experiment_name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"
        database = sqlite_database(uri)
        if database is not None:
            database.parent.mkdir(parents=True, exist_ok=True)
            self._local_root: str | None = str(database.parent)
            if artifact_location is None:
                artifact_location = (database.parent.resolve() / experiment_name).as_uri()
        else:
            self._local_root = None
        with store_creation_lock(uri):  # builds an MlflowClient (see tracking_client and `experiment`)
            super().__init__(
                experiment_name=experiment_name, run_name=run_name, tracking_uri=store_uri(uri), tags=tags,
                log_model=log_model, prefix=prefix, artifact_location=artifact_location, run_id=run_id,
            )
        self.experiment_name, self.tracking_uri = experiment_name, uri

    @property
    def experiment(self) -> MlflowClient:
        """The MLflow client, with the run created (and its experiment tagged as model training) on first use."""
        if self._initialized:
            return self._mlflow_client
        # mlflow.set_tracking_uri (called by Lightning here) exports MLFLOW_TRACKING_URI, which would then
        # override the configured URI of every later logger and subprocess; keep the user's value instead.
        user_value = os.environ.get("MLFLOW_TRACKING_URI")
        # MLflow creates (and migrates) a new SQLite store's tables on first use, and Lightning creates the
        # experiment when it finds none. Processes doing either at once (fits started together) fail, and racing
        # migrations can break the store for good, so one process at a time opens the store and starts its run.
        with store_creation_lock(self.tracking_uri):
            try:
                client = super().experiment
            finally:
                if user_value is None:
                    os.environ.pop("MLFLOW_TRACKING_URI", None)
                else:
                    os.environ["MLFLOW_TRACKING_URI"] = user_value
            # Off rank zero Lightning hands out a stand-in without an experiment.
            if isinstance(client, MlflowClient) and self.experiment_id is not None:
                ensure_experiment_kind(client, self.experiment_id)
        return client

    def log_hyperparams(self, params: dict[str, Any] | Any) -> None:
        """Lightning's, without LightningCLI's ``_instantiator`` entry (the name of its own hook, not a setting)."""
        if isinstance(params, dict):
            params = {key: value for key, value in params.items() if key != "_instantiator"}
        super().log_hyperparams(params)

    def finalize(self, status: str = "success") -> None:
        """Close the run; a Ctrl-C (KeyboardInterrupt) marks it KILLED rather than FAILED."""
        if status == "failed" and isinstance(sys.exc_info()[1], KeyboardInterrupt):
            status = "KILLED"
        # A local SQLite store is locked while another process writes it (a sweep worker, a second fit): the run's
        # final status is worth a few seconds' wait rather than a run left RUNNING.
        retry_locked(lambda: super(MLFlowLogger, self).finalize(status))

    def resume_run(self, run_id: str) -> None:
        """Log into an existing run (e.g. an interrupted one) and mark it RUNNING again."""
        self._run_id = run_id
        self._initialized = False
        self.experiment.update_run(run_id, status="RUNNING")

    def last_checkpoint(self, run_id: str) -> Path:
        """Where a run's local ``last.ckpt`` lives: ``<save_dir>/<experiment>/<run_id>/checkpoints/last.ckpt``."""
        return Path(self.save_dir) / self._experiment_name / run_id / "checkpoints" / "last.ckpt"

    def latest_unfinished_run(self) -> str | None:
        """Id of this experiment's newest run that did not finish and has a local ``last.ckpt``, if any."""
        experiment = self._mlflow_client.get_experiment_by_name(self._experiment_name)
        if experiment is None or self.save_dir is None:
            return None
        runs = self._mlflow_client.search_runs(
            [experiment.experiment_id], "attributes.status != 'FINISHED'", order_by=["attributes.start_time DESC"]
        )
        for run in runs:
            if self.last_checkpoint(run.info.run_id).is_file():
                return run.info.run_id
        return None

    @property
    def name(self) -> str | None:
        """The experiment's name, so local checkpoints sit beside its artifacts in ``mlruns/<name>/<run_id>/``."""
        return self._experiment_name if self._local_root else super().name

    @property
    def save_dir(self) -> str | None:
        """Local folder for checkpoints: the SQLite store's folder (``mlruns/``), else Lightning's default."""
        return self._local_root or super().save_dir


class LogConfigToRun(SaveConfigCallback):
    """Save the resolved config as the run's ``config.yaml`` artifact instead of into ``trainer.log_dir``.

    The stock callback asserts that ``trainer.log_dir`` exists, which fails for an
    SQLite or HTTP MLflow store.  With another logger it behaves as the stock one.
    """

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Log the config once, to MLflow when that is the logger."""
        if isinstance(trainer.logger, _LightningMLFlowLogger):
            if not self.already_saved and trainer.is_global_zero:
                self.save_config(trainer, pl_module, stage)
                self.already_saved = True
            return
        super().setup(trainer, pl_module, stage)

    def save_config(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Upload the config text to the MLflow run."""
        logger = trainer.logger
        if isinstance(logger, _LightningMLFlowLogger):
            text = self.parser.dump(self.config, skip_none=False)
            logger.experiment.log_text(logger.run_id, text, self.config_filename)
