"""``ddt-lightning ui``: the links it prints open each experiment's runs table in model-training mode."""

import signal
import socket
import subprocess
import sys
import time

import pytest
from mlflow import MlflowClient

from conftest import default_sigint, free_port
from ddt_lightning.ui import main as ui_main


def test_links_name_every_experiment_with_the_model_training_mode(tmp_path, capsys):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    cartpole = client.create_experiment("cartpole", artifact_location=(tmp_path / "a").as_uri())
    sweep = client.create_experiment("cartpole-sweep", artifact_location=(tmp_path / "b").as_uri())
    assert ui_main(["--tracking-uri", uri, "--port", "5123", "--links-only"]) == 0
    lines = capsys.readouterr().out.splitlines()
    # The URL ends its line, so a terminal's link takes no punctuation with it.
    assert lines[:2] == [f"MLflow UI on {uri} at http://127.0.0.1:5123", "each experiment's runs (model-training mode):"]
    # Sorted by name; MLflow's own "Default" experiment is left out while it has no run.
    assert [line.split()[0] for line in lines[2:]] == ["cartpole", "cartpole-sweep"]
    assert lines[2].split()[1] == f"http://127.0.0.1:5123/#/experiments/{cartpole}/runs?workflowType=machine_learning"
    assert lines[3].split()[1] == f"http://127.0.0.1:5123/#/experiments/{sweep}/runs?workflowType=machine_learning"
    # Once a run is logged there (from a script of the user's own), it is listed too.
    client.create_run("0")
    assert ui_main(["--tracking-uri", uri, "--port", "5123", "--links-only"]) == 0
    assert [line.split()[0] for line in capsys.readouterr().out.splitlines()[2:]] == [
        "Default", "cartpole", "cartpole-sweep"]



def test_an_ipv6_host_is_bracketed_in_the_links(tmp_path, capsys):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    experiment = MlflowClient(tracking_uri=uri).create_experiment("cartpole", artifact_location=tmp_path.as_uri())
    assert ui_main(["--tracking-uri", uri, "--host", "::1", "--port", "5123", "--links-only"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith(" at http://[::1]:5123") and lines[2].split()[1] == (
        f"http://[::1]:5123/#/experiments/{experiment}/runs?workflowType=machine_learning")


def test_a_tracking_server_gets_links_to_its_own_ui_and_no_second_server(monkeypatch, capsys):
    import ddt_lightning.tracking as tracking
    import ddt_lightning.ui as ui

    server = "http://127.0.0.1:5392"
    monkeypatch.setattr(tracking, "check_tracking_server", lambda uri, *args, **kwargs: None)  # as if it answered
    monkeypatch.setattr(ui, "experiment_links", lambda uri, ui_url: [f"cartpole  {ui_url}/#/experiments/1/runs"])
    monkeypatch.setattr(ui, "serve", lambda command: pytest.fail(f"started {command}"))  # mlflow ui refuses http
    assert ui_main(["--tracking-uri", server]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"MLflow UI of the tracking server {server}", "each experiment's runs (model-training mode):",
        f"cartpole  {server}/#/experiments/1/runs"]


def test_a_port_out_of_range_is_one_line_and_exit_2(tmp_path):
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", "ui", "--port", "70000", "--links-only",
                             "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr == "error: --port must be an integer in [1, 65535] but got 70000.\n"


def test_a_port_another_program_holds_is_one_line_before_any_server_starts(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    MlflowClient(tracking_uri=uri).create_experiment("cartpole", artifact_location=tmp_path.as_uri())
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        result = subprocess.run([sys.executable, "-m", "ddt_lightning", "ui", "--port", str(port), "--tracking-uri",
                                 uri], capture_output=True, text=True, timeout=120)
    assert (result.returncode, result.stdout) == (2, "")
    assert result.stderr == f"error: --port must be a free port on 127.0.0.1 but got {port} (Address already in use).\n"


def answers(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


def test_a_missing_database_is_one_line_and_not_created(tmp_path):
    missing = f"sqlite:///{tmp_path}/nope/mlflow.db"
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", "ui", "--links-only", "--tracking-uri", missing],
                            capture_output=True, text=True, timeout=120)
    assert (result.returncode, result.stderr) == (2, "error: --tracking-uri must be an existing MLflow database "
                                                     f"(ddt-lightning fit writes one) but got {missing!r}.\n")
    assert not (tmp_path / "nope").exists()


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "ctrl-c"])
def test_sigterm_or_ctrl_c_stops_the_whole_mlflow_server_quietly(tmp_path, stop):
    MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").search_experiments()  # the store a fit would make
    port = free_port()
    with open(tmp_path / "stderr.txt", "w") as stderr:
        command = subprocess.Popen([sys.executable, "-m", "ddt_lightning", "ui", "--port", str(port),
                                    "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"],
                                   stdout=subprocess.DEVNULL, stderr=stderr, preexec_fn=default_sigint)
        try:
            deadline = time.monotonic() + 90
            while not answers(port):
                assert command.poll() is None and time.monotonic() < deadline, "the MLflow UI never came up"
                time.sleep(0.5)
            command.send_signal(stop)
            assert command.wait(timeout=60) == 0
            # Nothing the server started may keep the port: before, its workers outlived a SIGTERM to the command.
            deadline = time.monotonic() + 30
            while answers(port) and time.monotonic() < deadline:
                time.sleep(0.5)
            assert not answers(port)
        finally:
            if command.poll() is None:
                command.kill()
    # Ctrl-C reaches the server's workers as SIGTERM: a SIGINT made each print a KeyboardInterrupt traceback.
    assert "Traceback" not in (tmp_path / "stderr.txt").read_text()


SERVE_STUBBORN = """
import sys
from ddt_lightning import ui
ui.STOP_GRACE_SECONDS = 1.0
# A server whose leader exits on SIGTERM but whose worker ignores it; the leader prints the worker's pid once the
# worker says it ignores SIGTERM (before that, a SIGTERM would kill it as any other).
leader = (
    "import subprocess, sys, time; "
    "worker = subprocess.Popen([sys.executable, '-c', 'import signal, time; "
    "signal.signal(signal.SIGTERM, signal.SIG_IGN); print(1, flush=True); time.sleep(600)'], "
    "stdout=subprocess.PIPE); "
    "worker.stdout.readline(); print(worker.pid, flush=True); time.sleep(600)"
)
sys.exit(ui.serve([sys.executable, "-c", leader]))
"""


def process_gone(pid: int) -> bool:
    """No such process, or only its zombie (a process nobody has reaped yet is dead all the same)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "ctrl-c"])
def test_a_worker_that_ignores_sigterm_is_killed_after_the_grace_and_a_second_signal_waits(stop):
    command = subprocess.Popen([sys.executable, "-c", SERVE_STUBBORN], stdout=subprocess.PIPE, text=True,
                               preexec_fn=default_sigint)
    try:
        worker = int(command.stdout.readline())
        started = time.monotonic()
        command.send_signal(stop)
        time.sleep(0.3)
        command.send_signal(stop)  # pressed twice: the clean-up goes on all the same
        assert command.wait(timeout=30) == 0
        # The leader left at once; the worker that ignores SIGTERM got SIGKILL once the 1 s grace had passed.
        assert 1.0 <= time.monotonic() - started < 20
        deadline = time.monotonic() + 5
        while not process_gone(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert process_gone(worker)
    finally:
        if command.poll() is None:
            command.kill()
