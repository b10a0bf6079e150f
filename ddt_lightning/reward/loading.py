"""Loading a trained reward: from a checkpoint file or an MLflow run, with the data settings it was fit on."""

from __future__ import annotations

import inspect
import os
import re
import tempfile
import typing
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ddt_lightning.checkpoints import load_checkpoint, reward_net_from_checkpoint
from ddt_lightning.checks import ConfigError, require, require_choice
from ddt_lightning.data import GymPreferenceDataModule, PreferenceDataModule, TrueReward
from ddt_lightning.explain import run_id_of
from ddt_lightning.reward_nets import RewardNet, imported_subclass

WHICH = ("best", "last")
_RUN_ID = re.compile(r"[0-9a-f]{32}")


@dataclass(frozen=True)
class LearnedReward:
    """A trained reward net with the data settings it was fit on, scoring raw env observations.

    Attributes:
        net: the trained network, in eval mode on the CPU.
        data_config: ``{"class_path": ..., "init_args": {...}}`` of the data module it was fit on.
        source: the checkpoint file it came from.
        run_id: the MLflow run, when loaded by run id or found in the checkpoint's path.
    """

    net: RewardNet
    data_config: dict
    source: str
    run_id: str | None = None

    @cached_property
    def _data(self) -> PreferenceDataModule:
        # Built once: features() runs on every env step.
        return self.data_module()

    @property
    def env_id(self) -> str | None:
        """The gym env id of a reward fit on :class:`~ddt_lightning.data.GymPreferenceDataModule` data, else None."""
        return self._data.env_id if isinstance(self._data, GymPreferenceDataModule) else None

    @property
    def observation_shape(self) -> tuple[int, ...] | None:
        """Shape of one raw observation of the env the data were made in, or None when they come from no env."""
        return self._data.observation_shape

    def features(self, observations: torch.Tensor | np.ndarray) -> torch.Tensor:
        """The net's input of raw env observations, as the data made it: ``[..., *obs_shape] -> [..., D]``.

        Raises:
            ConfigError: for observations of another shape, or a reward whose data come from no env.
        """
        return self._data.observation_features(observations)

    def __call__(self, observations: torch.Tensor | np.ndarray, hard: bool = False) -> torch.Tensor:
        """Reward of each raw observation ``[..., *obs_shape] -> [...]`` (the net's hard reward with ``hard``)."""
        require_hard_reward(self.net, hard)
        with torch.no_grad():
            features = self.features(observations)
            return self.net.hard_reward(features) if hard else self.net(features)

    def data_module(self) -> PreferenceDataModule:
        """A fresh data module from :attr:`data_config` (its data are built only on ``setup``)."""
        return build_object(self.data_config, PreferenceDataModule, "the reward's data")

    def true_reward(self) -> TrueReward | None:
        """The labeller the data were made with (Gym data), else None."""
        return self._data.true_reward if isinstance(self._data, GymPreferenceDataModule) else None


def require_hard_reward(net: RewardNet, hard: bool) -> None:
    """Fail in one line when ``hard`` asks for a hard reward that ``net`` does not have."""
    require(not hard or net.has_hard_reward, "hard", f"False for a reward net without a hard reward "
            f"({type(net).__name__})", hard)


def load_reward(source: str | os.PathLike, tracking_uri: str | None = None, which: str = "best", *,
                arg: str = "source") -> LearnedReward:
    """The reward in a checkpoint file, or in an MLflow run's checkpoint (``which``: its ``best`` or ``last``).

    ``source`` is a path (it ends in ``.ckpt``, names a folder or exists), else a run id in the store at
    ``tracking_uri`` (default: ``MLFLOW_TRACKING_URI``, else ``sqlite:///mlruns/mlflow.db``). A run's checkpoint
    is read from its local checkpoint folder when that holds it, else downloaded from its artifacts.
    ``arg`` names ``source`` in error messages (a command's flag).

    Raises:
        ConfigError: in one line for a missing or unsafe file, a checkpoint that is not a reward model's or lacks
            its data settings, or an unknown run.
    """
    require_choice(which, "which", WHICH)
    text = os.fspath(source)
    if isinstance(source, os.PathLike) or text.endswith(".ckpt") or os.sep in text or Path(text).exists():
        path = Path(text)
        found = run_id_of(path)
        run_id = found if found is not None and _RUN_ID.fullmatch(found) else None
    else:
        path, run_id = run_checkpoint(text, tracking_uri, which, arg), text
    checkpoint = load_checkpoint(path, arg)
    require_reward_model(checkpoint, path, arg)
    net = reward_net_from_checkpoint(checkpoint, path, arg).eval()
    reward = LearnedReward(net, data_config_of(checkpoint, path, arg), str(path), run_id)
    reward._data  # noqa: B018 - the data settings are checked now, before any use
    return reward


def require_reward_model(checkpoint: dict[str, Any], path: str | Path, arg: str = "source") -> None:
    """Fail in one line unless ``checkpoint`` (from ``load_checkpoint``) is a DDTRewardModel's."""
    from ddt_lightning.module import DDTRewardModel

    hyper_parameters = checkpoint.get("hyper_parameters")
    accepted = set(inspect.signature(DDTRewardModel.__init__).parameters) - {"self"}
    require(isinstance(hyper_parameters, dict) and "reward_net" in hyper_parameters
            and set(hyper_parameters) <= accepted, arg,
            "a checkpoint of a reward model (a DDTRewardModel, as `ddt-lightning fit` writes)", str(path))


def data_config_of(checkpoint: dict[str, Any], path: str | Path, arg: str = "source") -> dict[str, Any]:
    """``{"class_path", "init_args"}`` of the data a checkpoint was fit on, from LightningCLI's saved settings."""
    settings = checkpoint.get("datamodule_hyper_parameters")
    require(isinstance(settings, dict) and isinstance(settings.get("_class_path"), str), arg,
            "a checkpoint with the settings of the data it was fit on (as `ddt-lightning fit` saves them)",
            str(path))
    # LightningCLI marks its own entries with a leading underscore (_class_path, _instantiator).
    init_args = {key: value for key, value in settings.items() if not key.startswith("_")}
    return {"class_path": settings["_class_path"], "init_args": init_args}


def build_object(config: dict[str, Any], base: type, arg: str) -> Any:
    """An instance of the ``base`` subclass a ``{"class_path", "init_args"}`` config names, nested configs built too.

    Classes are found only by :func:`~ddt_lightning.reward_nets.imported_subclass` (imported modules and this
    package's own), so a config read from a checkpoint runs no other code. A nested config is built as the class
    its parameter is annotated with (``true_reward: TrueReward | None``: a TrueReward).

    Raises:
        ConfigError: for a class that is not such a subclass, or settings its constructor does not take.
    """
    cls = imported_subclass(config.get("class_path"), base, f"{arg}.class_path")
    hints = typing.get_type_hints(cls.__init__)
    init_args = {}
    for name, value in (config.get("init_args") or {}).items():
        if isinstance(value, dict) and "class_path" in value:
            value = build_object(value, _annotated_class(hints.get(name), f"{arg}.init_args.{name}"),
                                 f"{arg}.init_args.{name}")
        init_args[name] = value
    try:
        inspect.signature(cls).bind(**init_args)
    except TypeError as error:
        raise ConfigError(f"{arg}.init_args must be settings that {cls.__name__} takes but got "
                          f"{sorted(init_args)} ({error}).") from None
    return cls(**init_args)


def _annotated_class(annotation: Any, arg: str) -> type:
    """The one class in an annotation such as ``TrueReward | None``."""
    classes = [option for option in (typing.get_args(annotation) or (annotation,))
               if isinstance(option, type) and option is not type(None)]
    require(len(classes) == 1, arg, "a parameter annotated with one class, to build a class_path config as",
            annotation)
    return classes[0]


def run_checkpoint(run_id: str, tracking_uri: str | None = None, which: str = "best", arg: str = "source") -> Path:
    """A local copy of an MLflow run's ``best-*.ckpt`` (or ``last.ckpt``): its local checkpoint, else a download.

    Raises:
        ConfigError: for a run the store does not hold, or a run without that checkpoint.
    """
    from ddt_lightning.config_files import use_tracking_flag
    from ddt_lightning.tracking import resolve_tracking_uri

    # A store given here wins over MLFLOW_TRACKING_URI, as a command's --tracking-uri does, for every lookup below
    # (the logger that finds the local checkpoint folder reads the variable first).
    with use_tracking_flag(tracking_uri):
        return _run_checkpoint(run_id, resolve_tracking_uri(None), which, arg)


def _run_checkpoint(run_id: str, uri: str, which: str, arg: str) -> Path:
    from mlflow.exceptions import MlflowException

    from ddt_lightning.tracking import (MLFlowLogger, check_tracking_server, missing_sqlite_store,
                                        no_artifact_download_bars, tracking_client)

    # At once: MLflow's client retries an HTTP server that is down for minutes, then reports the run missing.
    check_tracking_server(uri, flag="--tracking-uri" if arg.startswith("--") else "tracking_uri")
    require(missing_sqlite_store(uri) is None, arg, f"a .ckpt file or the id of a run in the MLflow store {uri} (no "
            "such database)", run_id)
    client = tracking_client(uri)
    try:
        run = client.get_run(run_id)
    except MlflowException:
        raise ConfigError(f"{arg} must be a .ckpt file or the id of a run in the MLflow store {uri} but got "
                          f"{run_id!r}.") from None
    experiment = client.get_experiment(run.info.experiment_id).name
    # Where `ddt-lightning fit` keeps the run's checkpoints locally (tracking.py decides).
    folder = MLFlowLogger(experiment_name=experiment, tracking_uri=uri, run_id=run_id).last_checkpoint(run_id).parent
    local = sorted(folder.glob("best-*.ckpt")) if which == "best" else [folder / "last.ckpt"]
    if len(local) == 1 and local[0].is_file():
        return local[0]
    best = best_local_checkpoint(local, arg) if len(local) > 1 else None
    if best is not None:
        return best
    artifact = _checkpoint_artifact(client, run_id, which, arg)
    require(artifact is not None, arg, f"a run with a {'best-*' if which == 'best' else 'last'}.ckpt checkpoint "
            f"(in {folder} or among its artifacts)", run_id)
    # One folder per run and checkpoint, reused by later loads, so repeated loads do not pile up copies; the copy
    # outlives this call because policy workers reload the reward from its path.
    downloads = Path(tempfile.gettempdir()) / f"ddt_lightning-reward-{run_id}-{which}"
    downloads.mkdir(exist_ok=True)
    with no_artifact_download_bars():
        return Path(client.download_artifacts(run_id, artifact, str(downloads)))


def best_local_checkpoint(paths: list[Path], arg: str = "source") -> Path | None:
    """The best of several ``best-*.ckpt`` of one run (``save_top_k`` > 1), as its ModelCheckpoint ranked them.

    The newest of them (latest epoch and step) was saved after every change to the top k, so its callback state's
    ``best_model_path`` names the best of those still on disk. ``None`` when their states do not say (a
    ``save_weights_only`` checkpoint keeps no callback state, a file being written cannot be read yet): the run's
    artifacts decide then.
    """
    by_name = {path.name: path for path in paths}
    newest: tuple[tuple[int, int], Path] | None = None
    for path in paths:
        try:
            checkpoint = load_checkpoint(path, arg)
        except ConfigError:
            continue
        saved_at = (int(checkpoint.get("epoch", -1)), int(checkpoint.get("global_step", -1)))
        for state in (checkpoint.get("callbacks") or {}).values():
            best = state.get("best_model_path") if isinstance(state, dict) else None
            # By name: the folder may have moved since (a copied mlruns). Only a callback whose best is one of
            # these files counts (another ModelCheckpoint, of every n steps say, names files of its own).
            if isinstance(best, str) and Path(best).name in by_name and (newest is None or saved_at > newest[0]):
                newest = (saved_at, by_name[Path(best).name])
    return None if newest is None else newest[1]


def _checkpoint_artifact(client: Any, run_id: str, which: str, arg: str) -> str | None:
    """The artifact path of the run's best (by its logged score) or last checkpoint, if it has one.

    Raises:
        ConfigError: when the run has several best-* checkpoints and none has a logged score to rank them by.
    """
    import yaml

    from ddt_lightning.tracking import no_artifact_download_bars

    # Lightning's MLFlowLogger logs each checkpoint into a folder of its name, with a metadata.yaml of its score.
    candidates = []
    for folder in client.list_artifacts(run_id):
        name = Path(folder.path).name
        if not folder.is_dir or not (name.startswith("best-") if which == "best" else name == "last"):
            continue
        files = {Path(item.path).name: item.path for item in client.list_artifacts(run_id, folder.path)}
        checkpoint = files.get(f"{name}.ckpt")
        if checkpoint is not None:
            candidates.append((checkpoint, files.get("metadata.yaml")))
    if len(candidates) <= 1:
        return candidates[0][0] if candidates else None
    # Several best-* checkpoints (each logged as it became the best, or save_top_k > 1): the best logged score.
    scored = []
    with tempfile.TemporaryDirectory() as folder, no_artifact_download_bars():
        for checkpoint, metadata in candidates:
            if metadata is None:
                continue
            details = yaml.safe_load(Path(client.download_artifacts(run_id, metadata, folder)).read_text()) or {}
            mode = (details.get("Checkpoint") or {}).get("mode", "min")
            score = details.get("score")
            if isinstance(score, (int, float)):
                scored.append((score if mode == "max" else -score, checkpoint))
    require(bool(scored), arg, "a run whose best-* checkpoints have logged scores (metadata.yaml) to rank them by",
            f"{run_id} ({len(candidates)} best-* checkpoints, none scored)")
    return max(scored)[1]
