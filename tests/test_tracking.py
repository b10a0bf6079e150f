"""MLflow tracking: every experiment the logger creates or logs to opens in the UI's model-training mode."""

import pytest
from mlflow import MlflowClient

from ddt_lightning.checks import ConfigError
from ddt_lightning.tracking import (WRITE_ATTEMPTS, MLFlowLogger, check_tracking_server, ensure_experiment_kind,
                                    experiment_ui_url, retry_locked)

KIND = "mlflow.experimentKind"


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """One SQLite store for the module's tests (creating its tables takes seconds)."""
    folder = tmp_path_factory.mktemp("tracking")
    uri = f"sqlite:///{folder}/mlruns/mlflow.db"
    MlflowClient(uri).search_experiments()
    return uri


def log_once(uri: str, experiment_name: str) -> None:
    """Start a run in ``experiment_name`` through the project's logger and close it."""
    logger = MLFlowLogger(experiment_name=experiment_name, tracking_uri=uri)
    logger.log_metrics({"x": 1.0})
    logger.finalize("success")


@pytest.fixture(autouse=True)
def no_inherited_uri(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


def test_a_new_experiment_is_tagged_as_model_training(store):
    log_once(store, "new")
    assert MlflowClient(store).get_experiment_by_name("new").tags[KIND] == "custom_model_development"


def test_an_existing_experiment_without_a_kind_is_tagged(store):
    client = MlflowClient(store)
    experiment_id = client.create_experiment("untagged")
    assert KIND not in client.get_experiment(experiment_id).tags
    log_once(store, "untagged")
    assert client.get_experiment(experiment_id).tags[KIND] == "custom_model_development"


def test_a_kind_chosen_by_the_user_is_kept(store):
    client = MlflowClient(store)
    experiment_id = client.create_experiment("chosen", tags={KIND: "genai_development"})
    log_once(store, "chosen")
    ensure_experiment_kind(client, experiment_id)
    assert client.get_experiment(experiment_id).tags[KIND] == "genai_development"


def test_a_resumed_run_tags_its_experiment(store):
    client = MlflowClient(store)
    experiment_id = client.create_experiment("resumed")
    run_id = client.create_run(experiment_id).info.run_id
    logger = MLFlowLogger(experiment_name="resumed", tracking_uri=store, run_id=run_id)
    logger.log_metrics({"x": 1.0})
    assert logger.run_id == run_id
    assert client.get_experiment(experiment_id).tags[KIND] == "custom_model_development"


@pytest.mark.parametrize("ui_url", ["http://127.0.0.1:5000", "http://127.0.0.1:5000/"])
def test_the_experiment_link_names_the_model_training_mode(ui_url):
    assert experiment_ui_url(ui_url, "7") == "http://127.0.0.1:5000/#/experiments/7/runs?workflowType=machine_learning"


def test_closing_a_run_waits_out_a_locked_sqlite_store(in_tmp_path, monkeypatch):
    from lightning.pytorch.loggers import MLFlowLogger as LightningMLFlowLogger
    from mlflow.exceptions import MlflowException

    import ddt_lightning.tracking as tracking

    calls = []

    def finalize(self, status="success"):
        calls.append(status)
        if len(calls) < 3:  # locked twice, then the store is free
            raise MlflowException("(sqlite3.OperationalError) database is locked")

    monkeypatch.setattr(LightningMLFlowLogger, "finalize", finalize)
    monkeypatch.setattr(tracking.time, "sleep", lambda seconds: None)
    tracking.MLFlowLogger(experiment_name="locked").finalize("success")
    assert calls == ["success", "success", "success"]
    # Any other store error is not waited out.
    calls.clear()
    monkeypatch.setattr(LightningMLFlowLogger, "finalize", lambda self, status="success": (_ for _ in ()).throw(
        MlflowException("no such table")))
    with pytest.raises(MlflowException, match="no such table"):
        tracking.MLFlowLogger(experiment_name="other").finalize("success")


@pytest.mark.parametrize("uri", ["/nope/x", "mlruns", "file:///tmp/mlruns"])
def test_a_folder_as_the_store_is_one_line(uri, monkeypatch):
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    with pytest.raises(ConfigError, match=r"^tracking_uri must be a database or server store such as "
                                          rf"sqlite:///mlruns/mlflow.db \(MLflow refuses a folder\) but got '{uri}'\.$"):
        check_tracking_server(uri)
    check_tracking_server("sqlite:///mlruns/mlflow.db")  # a database store needs no check
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # MLflow's own opt-in to the file store
    check_tracking_server(uri)


def test_a_scheme_that_no_mlflow_store_has_is_one_line():
    with pytest.raises(ConfigError, match=r"^tracking_uri must be a store URI that MLflow knows, such as "
                                          r"sqlite:///mlruns/mlflow.db, postgresql://\.\.\. or http://host:port, "
                                          r"but got 'foo://bar'\.$"):
        check_tracking_server("foo://bar")
    check_tracking_server("postgresql+psycopg://user:secret@localhost:5432/mlflow")  # a driver: no connection made


@pytest.mark.parametrize(("api_status", "api_body", "refused"), [
    (403, b"Invalid Host header - possible DNS rebinding attack detected", True),  # mlflow server's own answer
    (200, b'{"experiments": []}', False),
    (401, b"You are not authenticated.", False),  # a login: MLflow's client says what it needs
])
def test_a_tracking_server_that_refuses_this_host_is_one_line(api_status, api_body, refused):
    import http.server
    import threading

    class Server(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            # As mlflow server does: /health answers whatever the Host header, the API only listed hosts.
            status, body = (200, b"OK") if self.path == "/health" else (api_status, api_body)
            self.send_response(status)
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Server)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    uri = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        if refused:
            host = uri.removeprefix("http://")
            with pytest.raises(ConfigError, match=rf"^tracking_uri must be a server that accepts the host '{host}' "
                                                  rf"but got '{uri}' \(it refused it: start it with --allowed-hosts "
                                                  rf"listing '{host}', or the Host a proxy in front of it sends\)\.$"):
                check_tracking_server(uri)
        else:
            check_tracking_server(uri)
    finally:
        server.shutdown()
        server.server_close()


@pytest.mark.parametrize(("uri", "host"), [
    ("http://dbhost:5000", "dbhost:5000"), ("https://user:secret@mlflow.example.org:443/", "mlflow.example.org"),
    ("http://mlflow.example.org", "mlflow.example.org"), ("http://[::1]:5000", "[::1]:5000"),
])
def test_the_host_a_tracking_server_is_told_to_allow_is_the_host_header_sent(uri, host):
    from ddt_lightning.tracking import host_header

    assert host_header(uri) == host  # no credentials, no default port


def test_data_that_refuse_their_settings_fail_before_fit_makes_a_run(in_tmp_path, capsys, monkeypatch):
    from conftest import CARTPOLE, tiny_cli_args
    from ddt_lightning.entry import main

    # MountainCar's own reward is -1 at every step, so no two snippets differ: only the rollouts can tell.
    args = ["fit", "--config", CARTPOLE, *tiny_cli_args(max_epochs=1), "--data.init_args.env_id", "MountainCar-v0",
            "--data.init_args.features", "[0, 1]", "--data.init_args.true_reward", "ddt_lightning.data.EnvReward",
            "--trainer.logger.init_args.tracking_uri", f"sqlite:///{in_tmp_path}/mlflow.db"]
    monkeypatch.setattr("sys.argv", ["ddt-lightning", *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.endswith("error: num_train_pairs must be <= the 0 distinct non-tied snippet pairs "
                                            "found in the train split (lower it, or set ties: half) but got 60.\n")
    client = MlflowClient(f"sqlite:///{in_tmp_path}/mlflow.db")
    assert [client.search_runs([e.experiment_id]) for e in client.search_experiments()] in ([], [[]])


def test_lightning_clis_instantiator_entry_is_not_logged_as_a_param(store):
    logger = MLFlowLogger(experiment_name="params", tracking_uri=store)
    logger.log_hyperparams({"lr": 0.01, "_instantiator": "lightning.pytorch.cli.instantiate_module"})
    logger.finalize("success")
    assert MlflowClient(store).get_run(logger.run_id).data.params == {"lr": "0.01"}


START_A_RUN_ON_GO = """
import pathlib, sys, time
from ddt_lightning.tracking import MLFlowLogger
folder = pathlib.Path(sys.argv[1])
(folder / f"ready{sys.argv[2]}").touch()
while not (folder / "go").exists():
    time.sleep(0.01)
logger = MLFlowLogger(experiment_name="together", tracking_uri=f"sqlite:///{folder}/mlruns/mlflow.db")
print(logger.run_id)
logger.finalize("success")
"""


def test_fits_that_start_together_on_a_new_store_each_get_their_run(tmp_path):
    import subprocess
    import sys
    import time

    from conftest import REPO

    # MLflow migrates a new SQLite store on first use; processes that did so at once failed (12 of 15 in three-way
    # races) and could leave the store broken for good. Four processes start their run at the same moment.
    starts = [subprocess.Popen([sys.executable, "-c", START_A_RUN_ON_GO, str(tmp_path), str(k)], cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in range(4)]
    deadline = time.monotonic() + 120
    while len(list(tmp_path.glob("ready*"))) < 4 and time.monotonic() < deadline:
        time.sleep(0.05)
    (tmp_path / "go").touch()
    outputs = [start.communicate(timeout=120) for start in starts]
    assert [start.returncode for start in starts] == [0] * 4, [err[-300:] for _, err in outputs]
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    (experiment,) = [e for e in client.search_experiments() if e.name == "together"]
    stored = {run.info.run_id: run.info.status for run in client.search_runs([experiment.experiment_id])}
    assert stored == {out.strip(): "FINISHED" for out, _ in outputs}


def test_a_sweep_whose_journal_sits_beside_the_store_starts_its_parent_run_without_waiting_on_itself(tmp_path):
    import threading

    from ddt_lightning.sweep.config import StorageSettings
    from ddt_lightning.sweep.storage import study_lock

    # The study lock of mlruns/mlflow.db.journal is mlruns/mlflow.db.lock; the sweep holds it while its logger takes
    # the store's lock, and flock does not nest in one process, so the two must be different files.
    uri, started = f"sqlite:///{tmp_path}/mlruns/mlflow.db", []

    def start_parent() -> None:
        with study_lock(StorageSettings(url=str(tmp_path / "mlruns" / "mlflow.db.journal")), "beside"):
            started.append(MLFlowLogger(experiment_name="beside", tracking_uri=uri).run_id)

    sweep = threading.Thread(target=start_parent, daemon=True)
    sweep.start()
    sweep.join(timeout=60)
    assert not sweep.is_alive() and len(started) == 1
    assert sorted(p.name for p in (tmp_path / "mlruns").glob("mlflow.db.*lock")) == ["mlflow.db.lock",
                                                                                       "mlflow.db.store-lock"]


def test_a_store_in_a_folder_this_user_cannot_write_is_read_without_a_lock_file(store, monkeypatch):
    import os
    from pathlib import Path

    from ddt_lightning.tracking import sqlite_database

    log_once(store, "shared")
    (run,) = MlflowClient(store).search_runs([MlflowClient(store).get_experiment_by_name("shared").experiment_id])
    folder = sqlite_database(store).parent
    (folder / "mlflow.db.store-lock").unlink()
    monkeypatch.setattr(os, "access", lambda path, mode: Path(path) != folder)  # a shared mlruns/, read-only
    logger = MLFlowLogger(experiment_name="shared", tracking_uri=store, run_id=run.info.run_id)
    assert logger.experiment.get_run(run.info.run_id).info.status == "FINISHED"
    assert not (folder / "mlflow.db.store-lock").exists()  # opening the lock file would have failed there


def test_the_default_store_follows_the_working_folder_within_one_process(tmp_path, monkeypatch):
    # MLflow keeps one store per URI string in a process; handed the relative default, a process that changed folder
    # (a notebook's os.chdir) logged into, and read from, the first folder's database.
    from ddt_lightning.tracking import DEFAULT_TRACKING_URI, tracking_client

    for name in ("first", "second"):
        (tmp_path / name).mkdir()
        monkeypatch.chdir(tmp_path / name)
        log_once(DEFAULT_TRACKING_URI, name)
        assert [e.name for e in tracking_client(DEFAULT_TRACKING_URI).search_experiments()] == [name, "Default"]
    for name in ("first", "second"):
        client = MlflowClient(f"sqlite:///{tmp_path / name}/mlruns/mlflow.db")
        assert [e.name for e in client.search_experiments()] == [name, "Default"]


@pytest.mark.parametrize(("message", "calls"), [("database is locked", WRITE_ATTEMPTS), ("no such table: runs", 1)])
def test_a_write_is_tried_again_only_while_the_store_is_locked(monkeypatch, message, calls):
    from mlflow.exceptions import MlflowException

    from ddt_lightning import tracking

    sleeps, tries = [], []
    monkeypatch.setattr(tracking.time, "sleep", sleeps.append)

    def write():
        tries.append(1)
        raise MlflowException(message)

    with pytest.raises(MlflowException, match=message):
        retry_locked(write, wait_s=0.5)
    # Locked: every attempt, waiting 0.5, 1.0, ... s between them. Any other error: raised at once.
    assert len(tries) == calls and sleeps == [0.5 * (n + 1) for n in range(calls - 1)]
