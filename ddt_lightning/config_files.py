"""What the commands' YAML configs share: reading the file, checking a section's keys, a ``{class_path, init_args}``
plug-in config, and the tracking section. Importing it imports neither torch nor SB3."""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ddt_lightning.checks import ConfigError, first_line, require, require_choice


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The YAML mapping of a config file (``ConfigError`` naming ``--config`` when it is missing or unreadable)."""
    path = Path(path)
    require(path.is_file(), "--config", "an existing config file (YAML)", str(path))
    try:
        loaded = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ConfigError(f"--config must be a readable YAML file but got {str(path)!r} ({first_line(error)}).") \
            from None
    require(isinstance(loaded, dict), "--config", "a YAML mapping of settings", str(path))
    return loaded


@dataclass(frozen=True)
class TrackingSettings:
    """The MLflow store and experiment (``None``: the store's default, and ``<reward experiment>-policy``)."""

    uri: str | None = None
    experiment: str | None = None


def tracking_settings(section: Any, uri: str | None, experiment: str | None) -> TrackingSettings:
    """The tracking section, with the ``--tracking-uri`` and ``--experiment`` flags applied."""
    section = {} if section is None else section
    require(isinstance(section, dict) and set(section) <= {"uri", "experiment"}, "tracking",
            "a mapping with uri and experiment", section)
    return TrackingSettings(uri=uri or section.get("uri"), experiment=experiment or section.get("experiment"))


@contextlib.contextmanager
def use_tracking_flag(flag: str | None) -> Iterator[None]:
    """Within the block, a command's ``--tracking-uri`` wins over ``MLFLOW_TRACKING_URI``, here and in the processes
    it starts; the variable is put back after it."""
    # Every lookup of the store (the commands', Lightning's logger's, the policy workers') reads the variable first,
    # so setting it is the one place the flag has to reach.
    before = os.environ.get("MLFLOW_TRACKING_URI")
    if flag:
        os.environ["MLFLOW_TRACKING_URI"] = flag
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = before


def config_section(loaded: dict[str, Any], key: str, allowed: set[str]) -> dict[str, Any]:
    """The mapping ``loaded[key]`` (empty when absent), every key in it one of ``allowed``."""
    section = loaded.get(key) or {}
    require(isinstance(section, dict), key, "a mapping", section)
    for name in section:
        require_choice(name, f"{key} key", sorted(allowed))
    return dict(section)


def class_path_of(cls: type) -> str:
    """The dotted ``class_path`` a config names ``cls`` by (its defining module, then its name)."""
    return f"{cls.__module__}.{cls.__qualname__}"


def class_config(value: Any, key: str) -> dict[str, Any]:
    """A checked ``{class_path, init_args}`` plug-in config (``init_args`` may be left out), read from a user's file:
    the modules its class paths (nested ones too) name are imported, as LightningCLI does for a fit config."""
    require(isinstance(value, dict) and isinstance(value.get("class_path"), str)
            and isinstance(value.get("init_args") or {}, dict), key, "a {class_path, init_args} mapping", value)
    import_class_modules(value, key)
    return {"class_path": value["class_path"], "init_args": dict(value.get("init_args") or {})}


def import_modules(names: Iterable[str], arg: str) -> None:
    """Import each named module (one with a labeller or reward net of the user's own); one line for one that fails."""
    for name in names:
        try:
            importlib.import_module(name)
        except Exception as error:  # an import runs the module's code: any error there is the user's to see
            raise ConfigError(f"{arg} must be an importable module but got {name!r} ({first_line(error)}).") \
                from None


def import_class_modules(config: Any, arg: str) -> None:
    """Import the module of every ``class_path`` in ``config`` (a user's file; a checkpoint's settings never come here,
    so they import nothing); a path whose module cannot be found is left to the class lookup to refuse."""
    if isinstance(config, dict):
        if isinstance(config.get("class_path"), str):
            module = _module_of(config["class_path"])
            if module is not None:
                import_modules([module], f"{arg}.class_path's module")
        for value in config.values():
            import_class_modules(value, arg)
    elif isinstance(config, list):
        for value in config:
            import_class_modules(value, arg)


def _module_of(class_path: str) -> str | None:
    """The longest leading part of ``class_path`` that names a module Python can find (``a.b`` of ``a.b.C``)."""
    parts = class_path.split(".")
    for split in range(len(parts) - 1, 0, -1):
        name = ".".join(parts[:split])
        try:
            if importlib.util.find_spec(name) is not None:
                return name
        except (ImportError, ValueError):  # a parent that is not a package, or not there
            continue
    return None


def named_class_config(name: str, current: dict[str, Any], names: dict[str, str], flag: str) -> dict[str, Any]:
    """The plug-in config a flag names (``names``: flag value -> class path): the config's own settings when it names
    that class already, else the class with its defaults."""
    require_choice(name, flag, names)
    class_path = names[name]
    if current.get("class_path", "").rpartition(".")[2] == class_path.rpartition(".")[2]:
        return current
    return {"class_path": class_path, "init_args": {}}
