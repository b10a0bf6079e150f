"""The sweep file: read, check every field before any trial, and build the sampler and pruner it names."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import yaml

from ddt_lightning.checks import ConfigError, require, require_choice, require_int_at_least, require_positive
from ddt_lightning.sweep.space import SearchParam, config_has_key, parse_search_space

SAMPLERS = {"tpe": optuna.samplers.TPESampler, "random": optuna.samplers.RandomSampler}
# Optuna 5 changed TPE's defaults, so a sweep file must say what it wants.
TPE_REQUIRED_OPTIONS = ("multivariate", "constant_liar", "n_startup_trials")
PRUNERS = {
    "none": optuna.pruners.NopPruner,
    "median": optuna.pruners.MedianPruner,
    "percentile": optuna.pruners.PercentilePruner,
    "threshold": optuna.pruners.ThresholdPruner,
    "successive_halving": optuna.pruners.SuccessiveHalvingPruner,
    "hyperband": optuna.pruners.HyperbandPruner,
}
DIRECTIONS = ("maximize", "minimize")
TOP_KEYS = {"base_configs", "overrides", "study_name", "n_trials", "objective", "objectives", "search_space", "sampler",
            "pruner", "storage", "mlflow", "torch_threads"}
LOGGER_CLASS = "ddt_lightning.tracking.MLFlowLogger"
# An objective measured after the fit, not logged by it: the best checkpoint's effective internal nodes.
EFFECTIVE_NODES = "effective_nodes"
# What DDTRewardModel logs every validation epoch (pref_acc_hard for a net with a hard reward, return_spearman for data
# with true rewards): the metrics a trial can score its epochs by, checked here rather than one fit into a trial.
VALIDATION_METRICS = ("val/loss", "val/pref_acc", "val/pref_acc_hard", "val/return_spearman")
# Optuna raises on trial.report in a multi-objective study, so no pruner can ever act there.
NO_PRUNER = {"name": "none"}


@dataclass(frozen=True)
class Objective:
    """The metric a trial maximises or minimises (its best epoch's value), and the metric that breaks ties."""

    metric: str = "val/pref_acc"
    direction: str = "maximize"
    tie_break_metric: str | None = "val/loss"
    tie_break_direction: str = "minimize"

    def rank_key(self, value: float, tie: float | None) -> tuple[float, bool, float]:
        """Sort key of a ``(value, tie-break)`` pair, best first: the better value, then the better tie-break.

        A missing tie-break ranks after any present one: an epoch or trial that lacks the metric
        cannot show that it is better. A NaN (``val/pref_acc`` when every pair ties, a Spearman of constant
        returns) ranks last as a value and as missing as a tie-break: NaN compares false with everything, so a
        sort would otherwise keep or skip it by where it falls.
        """
        sign = -1.0 if self.direction == "maximize" else 1.0
        tie_sign = -1.0 if self.tie_break_direction == "maximize" else 1.0
        missing_tie = tie is None or math.isnan(tie)
        return math.inf if math.isnan(value) else sign * value, missing_tie, 0.0 if missing_tie else tie_sign * tie


@dataclass(frozen=True)
class StorageSettings:
    """Where the study lives and how dead workers are found: heartbeat every ``heartbeat_interval`` seconds."""

    url: str | None = None
    heartbeat_interval: int = 10
    grace_period: int = 30
    max_retry: int = 2


@dataclass
class SweepConfig:
    """Everything a sweep file says, checked, with base config paths made absolute."""

    path: Path
    text: str
    base_configs: tuple[Path, ...]
    base: dict
    overrides: dict[str, Any]
    study_name: str
    n_trials: int
    objective: Objective
    space: tuple[SearchParam, ...]
    sampler: dict[str, Any]
    pruner: dict[str, Any]
    storage: StorageSettings
    experiment_name: str
    logger_tracking_uri: str | None
    torch_threads: int = 1
    timeout: float | None = None
    # Two or more for a multi-objective study, ``objective`` then being the first; empty for one objective.
    objectives: tuple[Objective, ...] = ()

    @property
    def directions(self) -> list[str]:
        """The study's direction of each objective, in order."""
        return [objective.direction for objective in self.objectives] or [self.objective.direction]

    @property
    def tracking_uri(self) -> str:
        """The MLflow store the trials log to, resolved as a fit resolves its logger's ``tracking_uri``."""
        # Imported here: the tracking module imports Lightning, which checking a sweep file does not need.
        from ddt_lightning.tracking import resolve_tracking_uri

        return resolve_tracking_uri(self.logger_tracking_uri)

    def make_sampler(self, draw: int | None = None) -> optuna.samplers.BaseSampler:
        """The configured sampler; for the study's ``draw``-th ask, seeded from ``(seed, draw)``."""
        options = {k: v for k, v in self.sampler.items() if k != "name"}
        if draw is not None and options.get("seed") is not None:
            # Workers each build their own sampler; one shared seed would make them all draw the same random
            # params. Seeding each ask by its index keeps a study reproducible and its workers' draws distinct.
            options["seed"] = int(np.random.SeedSequence([options["seed"], draw]).generate_state(1)[0])
        return SAMPLERS[self.sampler["name"]](**options)

    def make_pruner(self) -> optuna.pruners.BasePruner:
        """The configured pruner."""
        options = {k: v for k, v in self.pruner.items() if k != "name"}
        return PRUNERS[self.pruner["name"]](**options)


def merge_configs(configs: list[dict]) -> dict:
    """Merge configs as repeated ``--config`` flags do: later mappings override earlier ones key by key."""
    merged: dict = {}
    for config in configs:
        for key, value in config.items():
            if isinstance(value, dict) and isinstance(merged.get(key), dict):
                merged[key] = merge_configs([merged[key], value])
            else:
                merged[key] = value
    return merged


def _read_yaml(path: Path, arg: str) -> Any:
    require(path.is_file(), arg, "an existing YAML file", str(path))
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ConfigError(f"{arg} must be valid YAML but got {str(path)!r} ({type(error).__name__}).") from None


def _check_options(name: str, options: dict, factory: type, arg: str) -> None:
    # Build once now, so a misspelt option fails before any trial rather than in every worker.
    try:
        factory(**{k: v for k, v in options.items() if k != "name"})
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{arg} must be valid options of {factory.__name__} but got {options!r} ({error}).") from None


def parse_sampler(spec: Any) -> dict[str, Any]:
    """Check the ``sampler`` mapping: a known ``name``, a ``seed``, and for TPE the options Optuna 5 changed."""
    require(isinstance(spec, dict), "sampler", "a mapping with a 'name'", spec)
    require_choice(spec.get("name"), "sampler.name", SAMPLERS)
    require("seed" in spec, "sampler.seed", "set (an integer, for a reproducible study)", None)
    if spec["name"] == "tpe":
        for option in TPE_REQUIRED_OPTIONS:
            require(option in spec, f"sampler.{option}", "set explicitly for tpe (Optuna 5 changed its default)",
                    None)
    _check_options(spec["name"], spec, SAMPLERS[spec["name"]], "sampler")
    return dict(spec)


def parse_pruner(spec: Any) -> dict[str, Any]:
    """Check the ``pruner`` mapping: a known ``name`` and options its class accepts."""
    require(isinstance(spec, dict), "pruner", "a mapping with a 'name'", spec)
    require_choice(spec.get("name"), "pruner.name", PRUNERS)
    _check_options(spec["name"], spec, PRUNERS[spec["name"]], "pruner")
    return dict(spec)


def parse_objective(spec: Any) -> Objective:
    """Check the ``objective`` mapping (every field optional)."""
    spec = {} if spec is None else spec
    require(isinstance(spec, dict), "objective", "a mapping", spec)
    objective = Objective(
        metric=spec.get("metric", Objective.metric),
        direction=spec.get("direction", Objective.direction),
        tie_break_metric=spec.get("tie_break_metric", Objective.tie_break_metric),
        tie_break_direction=spec.get("tie_break_direction", Objective.tie_break_direction),
    )
    require(objective.metric != EFFECTIVE_NODES, "objective.metric",
            f"a metric the fit logs ({EFFECTIVE_NODES} is measured after the fit: name it under objectives)",
            objective.metric)
    require_choice(objective.metric, "objective.metric", VALIDATION_METRICS)
    if objective.tie_break_metric is not None:
        require_choice(objective.tie_break_metric, "objective.tie_break_metric", VALIDATION_METRICS)
    require_choice(objective.direction, "objective.direction", DIRECTIONS)
    require_choice(objective.tie_break_direction, "objective.tie_break_direction", DIRECTIONS)
    return objective


def parse_objectives(spec: Any) -> tuple[Objective, ...]:
    """Check the ``objectives`` list: two or more ``{metric, direction}`` mappings, each naming a metric once."""
    require(isinstance(spec, list) and len(spec) >= 2, "objectives",
            "a list of at least two {metric, direction} mappings (one objective goes under objective)", spec)
    objectives = []
    for index, entry in enumerate(spec):
        arg = f"objectives[{index}]"
        require(isinstance(entry, dict) and set(entry) == {"metric", "direction"}, arg,
                "a mapping of metric and direction", entry)
        require_choice(entry["metric"], f"{arg}.metric", (*VALIDATION_METRICS, EFFECTIVE_NODES))
        require_choice(entry["direction"], f"{arg}.direction", DIRECTIONS)
        # No tie-break: a multi-objective study ranks trials by the Pareto front, not by one value.
        objectives.append(Objective(entry["metric"], entry["direction"], tie_break_metric=None))
    metrics = [objective.metric for objective in objectives]
    require(len(set(metrics)) == len(metrics), "objectives", "a list naming each metric once", metrics)
    return tuple(objectives)


def parse_storage(spec: Any) -> StorageSettings:
    """Check the ``storage`` mapping (every field optional)."""
    spec = {} if spec is None else spec
    require(isinstance(spec, dict), "storage", "a mapping", spec)
    settings = StorageSettings(**{k: spec[k] for k in ("url", "heartbeat_interval", "grace_period", "max_retry")
                                  if k in spec})
    unknown = sorted(set(spec) - {"url", "heartbeat_interval", "grace_period", "max_retry"})
    require(not unknown, "storage", "a mapping of url, heartbeat_interval, grace_period, max_retry", unknown)
    require_int_at_least(settings.heartbeat_interval, "storage.heartbeat_interval", 1)
    require(isinstance(settings.grace_period, int) and settings.grace_period > settings.heartbeat_interval,
            "storage.grace_period", f"an integer > heartbeat_interval ({settings.heartbeat_interval})",
            settings.grace_period)
    require_int_at_least(settings.max_retry, "storage.max_retry", 0)
    return settings


def load_sweep_config(
    path: str | Path, n_trials: int | None = None, timeout: float | None = None, storage: str | None = None,
    study_name: str | None = None,
) -> SweepConfig:
    """Read and check a sweep file; command-line values (when given) replace the file's."""
    path = Path(path)
    spec = _read_yaml(path, "--config")
    require(isinstance(spec, dict), "--config", "a YAML mapping (a sweep file)", str(path))
    unknown = sorted(set(spec) - TOP_KEYS)
    require(not unknown, "the sweep file", f"a mapping of keys among {sorted(TOP_KEYS)}", unknown)
    bases = spec.get("base_configs")
    require(isinstance(bases, list) and len(bases) >= 1 and all(isinstance(b, str) for b in bases),
            "base_configs", "a non-empty list of fit config paths (relative to the sweep file)", bases)
    base_paths = tuple((path.parent / base).resolve() for base in bases)
    base_dicts = [_read_yaml(base, "base_configs") for base in base_paths]
    for base, config in zip(base_paths, base_dicts):
        require(isinstance(config, dict), "base_configs", "fit configs (YAML mappings)", str(base))
    overrides = spec.get("overrides") or {}
    require(isinstance(overrides, dict), "overrides", "a mapping of dotted config keys to values", overrides)
    base = merge_configs(base_dicts)
    space = parse_search_space(spec.get("search_space"))
    both = sorted({p.key for p in space} & set(overrides))
    require(not both, "overrides", "keys that are not also searched", both)
    for key in [p.key for p in space] + list(overrides):
        require(config_has_key(base, key), f"search_space key {key!r}" if key not in overrides else
                f"overrides key {key!r}", "a key of the base config", key)
    logger = (base.get("trainer") or {}).get("logger")
    require(isinstance(logger, dict) and logger.get("class_path") == LOGGER_CLASS, "trainer.logger",
            f"{LOGGER_CLASS} in the base config (trials log to MLflow)", logger)
    name = study_name if study_name is not None else spec.get("study_name")
    require(isinstance(name, str) and re.fullmatch(r"[A-Za-z0-9_.\-]+", name or "") is not None, "study_name",
            "a name of letters, digits, '_', '.' or '-'", name)
    trials = n_trials if n_trials is not None else spec.get("n_trials")
    require_int_at_least(trials, "n_trials", 1)
    if timeout is not None:
        require_positive(timeout, "--timeout")
    threads = spec.get("torch_threads", 1)
    require_int_at_least(threads, "torch_threads", 1)
    settings = parse_storage(spec.get("storage"))
    if storage is not None:
        settings = StorageSettings(storage, settings.heartbeat_interval, settings.grace_period, settings.max_retry)
    objectives: tuple[Objective, ...] = ()
    if "objectives" in spec:
        require("objective" not in spec, "objective", "absent when objectives is given (one or several objectives)",
                spec.get("objective"))
        objectives = parse_objectives(spec["objectives"])
        require(spec.get("pruner") in (None, NO_PRUNER), "pruner",
                "absent or {name: none} with several objectives (Optuna does not prune multi-objective studies)",
                spec.get("pruner"))
    mlflow_spec = spec.get("mlflow") or {}
    require(isinstance(mlflow_spec, dict) and set(mlflow_spec) <= {"experiment_name"}, "mlflow",
            "a mapping with only 'experiment_name'", mlflow_spec)
    return SweepConfig(
        path=path.resolve(),
        text=path.read_text(),
        base_configs=base_paths,
        base=base,
        overrides=dict(overrides),
        study_name=name,
        n_trials=trials,
        objective=objectives[0] if objectives else parse_objective(spec.get("objective")),
        space=space,
        sampler=parse_sampler(spec.get("sampler")),
        pruner=parse_pruner(spec.get("pruner") or NO_PRUNER),  # YAML's null reads as absent
        storage=settings,
        experiment_name=mlflow_spec.get("experiment_name", name),
        logger_tracking_uri=(logger.get("init_args") or {}).get("tracking_uri"),
        torch_threads=threads,
        timeout=timeout,
        objectives=objectives,
    )
