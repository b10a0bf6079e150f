"""``ddt-lightning explain --ckpt PATH``: print a checkpoint's rules and write (and log) all its diagnostics."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from ddt_lightning.checkpoints import load_checkpoint, reward_net_from_checkpoint
from ddt_lightning.checks import ConfigError, first_line, require
from ddt_lightning.config_files import import_modules, read_yaml, use_tracking_flag
from ddt_lightning.entry import CommandParser, exception_chain, help_description


def _data_section(text_or_path: str, arg: str = "--data") -> dict[str, Any]:
    """A ``{class_path, init_args}`` data section from ``--config``'s run config file, or from ``--data``'s YAML file
    or string (a whole run config also works)."""
    if arg == "--config":
        # --config is always a file: a missing one is said to be missing, not taken for a YAML string.
        loaded = read_yaml(text_or_path)
        rule = "a run config with a data section (class_path and init_args)"
    else:
        path = Path(text_or_path)
        rule = "a YAML file or string with class_path (and init_args)"
        try:
            loaded = yaml.safe_load(path.read_text() if path.is_file() else text_or_path)
        except yaml.YAMLError as error:
            raise ConfigError(f"--data must be {rule} but got {text_or_path!r} ({first_line(error)}).") from None
    section = loaded.get("data", loaded) if isinstance(loaded, dict) else loaded
    require(isinstance(section, dict) and "class_path" in section, arg, rule, text_or_path)
    return section


def datamodule_from(checkpoint: dict[str, Any], data: str | None, arg: str = "--data"):
    """The datamodule given by ``data`` (the value of the flag ``arg``: ``--data`` or ``--config``), else the one
    saved in the checkpoint by LightningCLI."""
    from lightning.pytorch.cli import instantiate_module

    from ddt_lightning.data import PreferenceDataModule
    from ddt_lightning.reward.loading import build_object, data_config_of

    if data is None:
        settings = dict(checkpoint.get("datamodule_hyper_parameters") or {})
        require("_class_path" in settings, "the checkpoint", "saved by `ddt-lightning fit` (datamodule settings "
                "with _class_path), or pass --config/--data", sorted(settings))
        # A checkpoint's settings import nothing by themselves (as load_reward's): only classes already imported,
        # by --import or this package, are built. A config file of the user's own imports its modules, as fit's does.
        return build_object(data_config_of(checkpoint, "the checkpoint"), PreferenceDataModule, "the checkpoint's data")
    section = _data_section(data, arg)
    settings = {"_class_path": section["class_path"], **(section.get("init_args") or {})}
    source = "a run config whose data class_path" if arg == "--config" else "a data section whose class_path"
    settings.pop("_instantiator", None)
    try:
        return instantiate_module(PreferenceDataModule, settings)
    except argparse.ArgumentError as error:
        # jsonargparse raises this while it resolves the class path, before any data module code runs, with a page
        # about union types; the innermost cause (the failed import or lookup) is the line that says what is wrong.
        raise ConfigError(f"{arg} must be {source} names an importable PreferenceDataModule subclass but got "
                          f"{settings['_class_path']!r} ({first_line(_innermost_cause(error))}).") from None
    except ValueError as error:
        # An init_args key the class does not take reaches its __init__ as a TypeError, which jsonargparse wraps in a
        # ValueError about union types. Any other error (a ConfigError of the module's own, a bug) stays as it is.
        cause = _innermost_cause(error)
        if not (isinstance(cause, TypeError) and "__init__()" in str(cause)):
            raise
        given = sorted(key for key in settings if not key.startswith("_"))
        raise ConfigError(f"{arg} must be init_args that {settings['_class_path']} takes but got {given} "
                          f"({first_line(cause)}).") from None


def _innermost_cause(error: BaseException) -> BaseException:
    """The last exception in ``error``'s chain of causes."""
    *_, innermost = exception_chain(error)
    return innermost


def run_id_of(checkpoint_path: Path) -> str | None:
    """The MLflow run id in a checkpoint path ``.../<run_id>/checkpoints/x.ckpt`` (or ``.../<run_id>/artifacts/``)."""
    # The marker nearest the file: a folder named "checkpoints" higher up (/srv/checkpoints/...) is not the run's.
    parts = checkpoint_path.resolve().parts
    for index in range(len(parts) - 2, 0, -1):
        if parts[index] in ("checkpoints", "artifacts"):
            return parts[index - 1]
    return None


def run_to_log_to(run_id_flag: str | None, checkpoint_path: Path) -> tuple[Any, Any] | str:
    """``(client, run)`` of the run the diagnostics go to, or the line saying why they are not logged.

    Looked up before any work: an unreachable server or an unknown ``--run-id`` fails in one line at once. A run id
    read off the checkpoint path that the store does not hold is only a note (the checkpoint may have been copied).
    """
    from ddt_lightning.tracking import (check_tracking_server, missing_sqlite_store, resolve_tracking_uri,
                                        tracking_client)

    run_id = run_id_flag or run_id_of(checkpoint_path)
    if run_id is None:
        return "not logged to MLflow: no run id in the checkpoint path (pass --run-id)"
    uri = resolve_tracking_uri(None)
    check_tracking_server(uri)
    if (missing := missing_sqlite_store(uri)) is not None:  # explain run from another folder than the fit's, say
        require(run_id_flag is None, "--run-id", f"a run in the MLflow store {uri} (no such database)", run_id_flag)
        return f"not logged to MLflow: no store at {missing} (pass --tracking-uri)"
    client = tracking_client(uri)
    try:
        run = client.get_run(run_id)
    except Exception as error:  # noqa: BLE001 - any store error means we cannot log here
        require(run_id_flag is None, "--run-id", f"a run in the MLflow store {uri}", run_id_flag)
        return f"not logged to MLflow: run {run_id} not found ({type(error).__name__})"
    return client, run


def _log_to_run(client: Any, run: Any, out: Path, diagnostics) -> str:
    from ddt_lightning.diagnostics.callback import log_diagnostics
    from ddt_lightning.tracking import ensure_experiment_kind

    ensure_experiment_kind(client, run.info.experiment_id)
    log_diagnostics(client, run.info.run_id, out, diagnostics)
    return f"logged to MLflow run {run.info.run_id}"


def main(argv: list[str]) -> int:
    """Entry point of ``ddt-lightning explain``."""
    parser = CommandParser(prog="ddt-lightning explain", description=help_description(__doc__))
    parser.add_argument("--ckpt", required=True, help="checkpoint written by `ddt-lightning fit`")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--config", help="the run's config YAML; its data section rebuilds the datamodule")
    source.add_argument("--data", help="a data section (YAML file or string with class_path and init_args)")
    parser.add_argument("--out", default="explain", help="folder for every file (default: ./explain)")
    parser.add_argument("--map-features", type=int, nargs=2, default=(0, 1), metavar=("X", "Y"),
                        help="the two features of the 2-D maps (low-dimensional inputs)")
    parser.add_argument("--run-id", help="MLflow run to log to (default: taken from the checkpoint path)")
    parser.add_argument("--tracking-uri", help="MLflow store (default: MLFLOW_TRACKING_URI, else mlruns/mlflow.db)")
    parser.add_argument("--no-log", action="store_true", help="do not log to MLflow")
    parser.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                        help="import MODULE first: the module of a labeller or reward net of your own that the reward "
                             "names (repeatable)")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    import_modules(args.imports, "--import")
    path = Path(args.ckpt)
    checkpoint = load_checkpoint(path, arg="--ckpt")
    with use_tracking_flag(args.tracking_uri):
        target = None if args.no_log else run_to_log_to(args.run_id, path)

        from ddt_lightning.diagnostics.node_maps import require_map_features
        from ddt_lightning.diagnostics.outputs import write_diagnostics

        reward_net = reward_net_from_checkpoint(checkpoint, path, arg="--ckpt")
        # Checked on the network's input size, before the datamodule collects any data. A 1-feature input gets no maps;
        # an image's maps are per pixel and ignore the two features, whose indices its pixel count bounds all the same.
        if reward_net.input_dim >= 2:
            require_map_features(args.map_features, reward_net.input_dim, "--map-features")
        datamodule = (datamodule_from(checkpoint, args.config, "--config") if args.config is not None
                      else datamodule_from(checkpoint, args.data))
        source = "--config" if args.config is not None else "--data" if args.data is not None else "--ckpt's data"
        require(datamodule.input_dim == reward_net.input_dim, source,
                f"data of the {reward_net.input_dim} input features the reward takes", datamodule.input_dim)
        out = Path(args.out)
        diagnostics = write_diagnostics(reward_net, datamodule, out, tuple(args.map_features))
        if diagnostics.rules:
            print(diagnostics.rules)
        for note in diagnostics.notes:
            print(note)
        for finding in diagnostics.report.get("feature_reliance", {}).get("findings", []):
            print(f"- {finding}")
        print("\n".join(f"{key} = {value:.4f}" for key, value in diagnostics.metrics.items()))
        print(f"wrote {len(diagnostics.files)} files to {out}/: {', '.join(diagnostics.files)}")
        if target is not None:
            print(target if isinstance(target, str) else _log_to_run(*target, out, diagnostics))
        print(f"explain took {time.perf_counter() - started:.1f} s")
        return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
