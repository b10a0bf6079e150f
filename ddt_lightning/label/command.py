"""``ddt-lightning label``: a local page where a person says which of two snippets is better, and the export of
the answers as a ``.npz`` that ``fit`` (or the next ``online`` round) learns from.

Every bad input is one ``error:`` line and exit status 2, before the server starts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ddt_lightning.checks import (
    ConfigError, exit_2_on_config_error, port_in_use, require, require_free_port,
)
from ddt_lightning.config_files import class_config, use_tracking_flag
from ddt_lightning.entry import CommandParser, help_description

if TYPE_CHECKING:
    from ddt_lightning.label.server import FinishedPage

DEFAULT_PORT = 8765
LOCALHOST = "127.0.0.1"
ONLINE_POLL_SECONDS = 5.0  # how often a finished page of an online run asks for the next round's pairs


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments."""
    parser = CommandParser(prog="ddt-lightning label", description=help_description(__doc__))
    parser.add_argument("--store", help="the answers' SQLite store (made by --config with --pairs)")
    parser.add_argument("--config", help="a fit config (configs/cartpole.yaml): its data module's trajectories")
    parser.add_argument("--pairs", type=int, help="pairs to draw from those trajectories (a new store only)")
    parser.add_argument("--seed", type=int, help="seed of the drawn pairs and of the export's split (default: the one "
                        "the store was made with, else 0)")
    parser.add_argument("--online-run", metavar="PARENT_RUN_ID",
                        help="serve the pairs an `online` call with the StoreLabeller is waiting on")
    parser.add_argument("--tracking-uri", help="MLflow store of --online-run (default: MLFLOW_TRACKING_URI, else "
                                               "sqlite:///mlruns/mlflow.db)")
    parser.add_argument("--export", metavar="NPZ", help="write the store's answers to this .npz and exit")
    parser.add_argument("--host", default=LOCALHOST, help="address to bind (default 127.0.0.1; others need --token)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="port (0: any free one)")
    parser.add_argument("--token", help="a secret every request must carry (needed with --host)")
    return parser


def read_data_config(path: str) -> dict[str, Any]:
    """The ``data`` section (class_path and init_args) of a fit config."""
    import yaml

    file = Path(path)
    require(file.is_file(), "--config", "an existing fit config file (YAML)", path)
    loaded = yaml.safe_load(file.read_text()) or {}
    data = loaded.get("data") if isinstance(loaded, dict) else None
    require(isinstance(data, dict) and isinstance(data.get("class_path"), str), "--config",
            "a fit config with a data section (class_path and init_args)", path)
    return class_config(data, "--config's data")


def online_store(run_id: str, tracking_uri: str | None) -> tuple[str, dict[str, Any]]:
    """``(store path, data config)`` of an online parent run whose labeller is the page's."""
    import mlflow.artifacts
    from mlflow.exceptions import MlflowException

    from ddt_lightning.online.runs import SETTINGS_ARTIFACT
    from ddt_lightning.tracking import (check_tracking_server, no_artifact_download_bars, resolve_tracking_uri,
                                        tracking_client)

    uri = resolve_tracking_uri(tracking_uri)
    check_tracking_server(uri)
    try:
        run = tracking_client(uri).get_run(run_id)
        with no_artifact_download_bars():
            settings = mlflow.artifacts.load_dict(f"{run.info.artifact_uri}/{SETTINGS_ARTIFACT}")
    except MlflowException:
        raise ConfigError(f"--online-run must be the run id of an online parent run in {uri} but got "
                          f"{run_id!r}.") from None
    labeller = settings.get("labeller") or {}
    require(labeller.get("class_path", "").endswith("StoreLabeller"), "--online-run",
            "an online run whose labeller is ddt_lightning.label.StoreLabeller", run_id)
    store = (labeller.get("init_args") or {}).get("store", "labels/online.sqlite")
    return store, settings["data"]


@exit_2_on_config_error
def main(argv: list[str]) -> int:
    """Run ``ddt-lightning label``; a bad input is one ``error:`` line and exit status 2."""
    args = build_parser().parse_args(argv)
    with use_tracking_flag(args.tracking_uri):
        return run(args)


def run(args: argparse.Namespace) -> int:
    """Check the flags, fill or open the store, then export or serve."""
    store, store_path = prepare_store(args)
    if args.export is not None:
        from ddt_lightning.label.export import export_store

        written, agreement = export_store(store, args.export, args.seed)
        print(f"wrote {written} labelled pairs to {args.export}")
        print(agreement.line())
        return 0
    return serve(store, store_path, args)


def prepare_store(args: argparse.Namespace) -> tuple[Any, str]:
    """Check the flags, then open the store (and fill a new one with ``--pairs``); returns it and its path."""
    require(0 <= args.port <= 65535, "--port", "a port number in [0, 65535] (0: any free one)", args.port)
    require(args.host == LOCALHOST or bool(args.token), "--token", f"given when --host is not {LOCALHOST} (every "
            "request must then carry it)", args.token)
    require(args.pairs is None or args.config is not None, "--config", "given with --pairs (the trajectories to "
            "draw them from)", None)
    require(args.pairs is None or args.pairs >= 1, "--pairs", "an integer >= 1", args.pairs)
    require(args.export is None or str(args.export).endswith(".npz"), "--export", "a path ending in .npz (the "
            "preference file fit reads)", args.export)
    require(args.online_run is None or args.config is None, "--config", "left out with --online-run (the run "
            "says what it labels)", args.config)
    config_path = args.config
    if args.online_run is not None:
        store_path, data_config = online_store(args.online_run, args.tracking_uri)
        store_path = args.store or store_path
    else:
        require(args.store is not None, "--store", "given (or --online-run)", None)
        store_path = args.store
        data_config = read_data_config(args.config) if args.config else None
    from ddt_lightning.label.store import open_label_store

    # Opening a store creates a missing one (and its folder); only --pairs fills a new one, so anything else would
    # leave an empty file behind. For the same reason a new store's data module is built before the store is opened:
    # a data section it refuses must leave no empty store. A path that exists (a store, or a folder the opening
    # refuses at once) is opened first.
    new_store_data = (pair_source(data_config) if args.pairs is not None and not Path(store_path).exists()
                      else None)
    if args.export is not None and args.pairs is None:
        require(Path(store_path).is_file(), "--store", "an existing store to export", store_path)
    elif args.online_run is not None:
        require(Path(store_path).is_file(), "--store", f"the label store of online run {args.online_run}, which "
                "its first round writes", store_path)
    elif args.pairs is None:
        require(Path(store_path).is_file(), "--store", "an existing store, or give --config and --pairs to make one",
                store_path)
    store = open_label_store(store_path, "--store")
    if data_config is not None:
        store.set_meta("data_config", json.dumps(data_config))
        # An online run's config is not a fit config, so its store names none (the finished page says so).
        store.set_meta("config", config_path or "")
        init_args = data_config["init_args"]
        store.set_meta("val_fraction", str(init_args.get("val_fraction", 0.2)))
        store.set_meta("test_fraction", str(init_args.get("test_fraction", 0.2)))
        # A store keeps the seed it was made with: serving it again, with or without --seed, must not reshuffle
        # its later exports (a --seed given with --export splits that one export only).
        if store.meta("seed") is None:
            store.set_meta("seed", str(args.seed or 0))
    if args.pairs is not None:
        held = len(store.pairs())
        if held:
            print(f"the store holds {held} pairs already: serving those (--pairs is used for a new store only)")
        else:
            fill(store, new_store_data if new_store_data is not None else pair_source(data_config), args.pairs,
                 args.seed or 0)
    return store, store_path


def pair_source(data_config: dict[str, Any]) -> Any:
    """The data module ``data_config`` names, set up for fit, once checked to cut snippets of one length."""
    from ddt_lightning.data import PreferenceDataModule
    from ddt_lightning.reward.loading import build_object

    data = build_object(data_config, PreferenceDataModule, "--config's data")
    data.setup("fit")
    length = getattr(data, "snippet_length", None)
    require(isinstance(length, int), "--config's data", "a data module with a snippet_length", type(data).__name__)
    return data


def fill(store: Any, data: Any, count: int, seed: int) -> None:
    """Draw ``count`` pairs from the trajectories of ``data`` (a :func:`pair_source`) into an empty store, without
    reading any reward."""
    import torch

    from ddt_lightning.online.queries import propose_pairs

    length = data.snippet_length
    pool = data.trajectories
    queries = propose_pairs(pool, torch.arange(pool.num_trajectories), count, length,
                            torch.Generator().manual_seed(seed))
    store.add_pairs(pool, queries.trajectory, queries.start, queries.length)


def finished_page(store_path: str, config: str | None, online_run: str | None) -> FinishedPage:
    """What the page shows once every pair is answered: for a store of its own, export the answers and fit on
    them; for an online run's store, nothing to run (the waiting round goes on), and the page asks again for the
    next round's pairs."""
    from ddt_lightning.label.server import FinishedPage

    if online_run is not None:
        return FinishedPage(f"Every pair asked so far is answered. Thank you! Online run {online_run} goes on by "
                            "itself; its next round's pairs appear here when it adds them.",
                            poll_seconds=ONLINE_POLL_SECONDS)
    export = str(Path(store_path).with_suffix(".npz"))
    return FinishedPage("All pairs are answered. Thank you! To fit a reward on the answers:",
                        f"ddt-lightning label --store {store_path} --export {export}\n"
                        f"ddt-lightning fit --config {config or '<your fit config>'} "
                        f"--data ddt_lightning.data.NpzPreferenceDataModule --data.path {export}")


def serve(store: Any, store_path: str, args: argparse.Namespace) -> int:
    """Serve the page until Ctrl-C."""
    from werkzeug.serving import make_server

    from ddt_lightning.label.render import domain_of
    from ddt_lightning.label.server import create_app

    data_config = json.loads(store.meta("data_config") or "{}")
    domain = domain_of(data_config, store.pool.state_shape)
    app = create_app(store, domain, finished_page(store_path, store.meta("config"), args.online_run), args.token)
    # werkzeug answers a port in use with two lines of its own and exit 1: try the address first.
    require_free_port(args.host, args.port, "--port", any_port=True)
    try:
        server = make_server(args.host, args.port, app, threaded=True)
    except OSError as error:
        raise port_in_use(args.host, args.port, "--port", error, any_port=True) from None
    query = f"?token={args.token}" if args.token else ""
    print(f"labelling page: http://{args.host}:{server.server_port}/{query}  (Ctrl-C to stop)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        app.extensions["ddt_media"].close()
    return 0
