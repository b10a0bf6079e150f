"""``ddt-lightning ui``: serve the MLflow UI on the project's store and print each experiment's runs-table link.

MLflow 3.18's UI takes its mode (GenAI or model training) from the link, else from the browser's last choice,
which starts as GenAI; the experiment's ``mlflow.experimentKind`` tag does not change that. So this command
prints, for every experiment, the link that opens its runs table in model-training mode, then runs
``mlflow ui`` with the same store.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import time
import urllib.parse

from ddt_lightning.entry import CommandParser, help_description

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5000


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments."""
    parser = CommandParser(prog="ddt-lightning ui", description=help_description(__doc__))
    parser.add_argument("--tracking-uri", help="MLflow store (default: MLFLOW_TRACKING_URI, else mlruns/mlflow.db)")
    parser.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST})")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT})")
    parser.add_argument("--links-only", action="store_true", help="print the links and exit without serving")
    return parser


def experiment_links(tracking_uri: str, ui_url: str) -> list[str]:
    """One line per experiment of the store (MLflow's empty Default left out): its name and the link to its runs table
    in model-training mode."""
    from ddt_lightning.tracking import experiment_ui_url, tracking_client

    client = tracking_client(tracking_uri)
    experiments = client.search_experiments(order_by=["name ASC"])
    # MLflow makes its "Default" experiment (id 0) in every store; the project never logs there, so it is listed
    # only once it holds a run (one logged from a user's own script, say).
    experiments = [experiment for experiment in experiments
                   if experiment.experiment_id != "0" or client.search_runs(["0"], max_results=1)]
    width = max((len(experiment.name) for experiment in experiments), default=0)
    return [f"{experiment.name:<{width}}  {experiment_ui_url(ui_url, experiment.experiment_id)}"
            for experiment in experiments]


def main(argv: list[str]) -> int:
    """Entry point of ``ddt-lightning ui``."""
    args = build_parser().parse_args(argv)
    from ddt_lightning.checks import require, require_free_port

    require(1 <= args.port <= 65535, "--port", "an integer in [1, 65535]", args.port)
    # tracking imports Lightning (seconds): only once the arguments are known to be good.
    from ddt_lightning.config_files import use_tracking_flag
    from ddt_lightning.tracking import check_tracking_server, missing_sqlite_store, resolve_tracking_uri, url_host

    with use_tracking_flag(args.tracking_uri):
        tracking_uri = resolve_tracking_uri(None)
        check_tracking_server(tracking_uri)
        # The UI only reads: a store that is not there is a typo (or no fit yet), not one to create empty.
        require(missing_sqlite_store(tracking_uri) is None, "--tracking-uri" if args.tracking_uri else "tracking_uri",
                "an existing MLflow database (ddt-lightning fit writes one)", tracking_uri)
        # A tracking server serves its own UI (`mlflow ui` serves only database and file stores): link to it.
        server = urllib.parse.urlparse(tracking_uri).scheme in ("http", "https")
        if not (server or args.links_only):
            # mlflow ui would say it in a dozen lines of its workers' and exit 1: try the address first.
            require_free_port(args.host, args.port, "--port")
        if server:
            ui_url, where = tracking_uri, f"of the tracking server {tracking_uri}"
        else:
            ui_url = f"http://{url_host(args.host)}:{args.port}"
            where = f"on {tracking_uri} at {ui_url}"
        # The URL ends its line: a terminal that makes it a link takes no punctuation after it into the link.
        print(f"MLflow UI {where}\neach experiment's runs (model-training mode):")
        print("\n".join(experiment_links(tracking_uri, ui_url)) or "(no experiments yet)", flush=True)
        if server or args.links_only:
            return 0
        return serve([sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", tracking_uri,
                      "--host", args.host, "--port", str(args.port)])


#: Seconds the server's processes get to exit after SIGTERM before they are killed: a Ctrl-C must never hang.
STOP_GRACE_SECONDS = 15.0


class _StopRequested(Exception):
    """SIGTERM, turned into an exception so that it stops the server the way Ctrl-C does."""


def _raise_stop(signum: int, frame: object) -> None:
    raise _StopRequested


def _group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


def _stop_group(server: subprocess.Popen) -> None:
    """SIGTERM to the server's whole process group; SIGKILL to what is left of it after the grace."""
    group = server.pid  # start_new_session: the server leads a group of its own
    with contextlib.suppress(ProcessLookupError):
        os.killpg(group, signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_SECONDS
    # The leader can exit while a worker it started still runs (one still starting up on a busy machine, say),
    # so the whole group is watched, not the leader alone; polling the leader reaps it.
    while (server.poll() is None or _group_alive(group)) and time.monotonic() < deadline:
        time.sleep(0.1)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(group, signal.SIGKILL)
    server.wait()


def serve(command: list[str]) -> int:
    """Run the server until it exits, or until this process gets SIGTERM or Ctrl-C, which stop all of it."""
    # `mlflow ui` starts workers of its own (uvicorn, huey consumers). A signal sent to this process alone (kill,
    # timeout, docker stop) would leave them holding the port, so the server runs in a process group of its own
    # and each stop signal goes to the whole group.
    server = subprocess.Popen(command, start_new_session=True)
    previous_term = signal.signal(signal.SIGTERM, _raise_stop)
    previous_int = signal.getsignal(signal.SIGINT)
    try:
        return server.wait()
    except (KeyboardInterrupt, _StopRequested):
        # SIGTERM, not SIGINT, to the group: MLflow's job runner and huey consumers print a KeyboardInterrupt
        # traceback each on SIGINT. Another Ctrl-C or SIGTERM must not cut the clean-up short: the server's group
        # has a session of its own, so the terminal could not reach what was left of it.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _stop_group(server)
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_int)
