"""The search space: dotted config keys mapped to Optuna distributions, checked against the base config."""

from __future__ import annotations

import decimal
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import optuna

from ddt_lightning.checks import is_number, require, require_choice

PARAM_TYPES = ("int", "float", "categorical")


@dataclass(frozen=True)
class SearchParam:
    """One searched config key: ``type`` int/float over ``[low, high]`` (optionally log or stepped), or categorical."""

    key: str
    type: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: tuple[Any, ...] = ()

    def distribution(self) -> optuna.distributions.BaseDistribution:
        """The Optuna distribution :meth:`suggest` samples from (what a study stores with each trial)."""
        if self.type == "int":
            return optuna.distributions.IntDistribution(int(self.low), int(self.high), log=self.log,
                                                        step=int(self.step or 1))
        if self.type == "float":
            return optuna.distributions.FloatDistribution(self.low, self.high, log=self.log, step=self.step)
        return optuna.distributions.CategoricalDistribution(list(self.choices))

    def suggest(self, trial: optuna.Trial) -> Any:
        """Sample this key's value in ``trial`` (an enqueued retry gets its fixed value back)."""
        if self.type == "int":
            return trial.suggest_int(self.key, int(self.low), int(self.high), step=int(self.step or 1), log=self.log)
        if self.type == "float":
            return trial.suggest_float(self.key, self.low, self.high, step=self.step, log=self.log)
        return trial.suggest_categorical(self.key, list(self.choices))


def parse_search_param(key: str, spec: Any) -> SearchParam:
    """Check one ``search_space`` entry (``{type, low, high, log, step}`` or ``{type: categorical, choices}``)."""
    arg = f"search_space[{key!r}]"
    require(isinstance(spec, dict), arg, "a mapping with a 'type'", spec)
    require_choice(spec.get("type"), f"{arg}.type", PARAM_TYPES)
    allowed = {"type", "choices"} if spec["type"] == "categorical" else {"type", "low", "high", "log", "step"}
    unknown = sorted(set(spec) - allowed)
    require(not unknown, arg, f"a mapping with keys among {sorted(allowed)}", unknown)
    if spec["type"] == "categorical":
        choices = spec.get("choices")
        require(isinstance(choices, list) and len(choices) >= 1, f"{arg}.choices", "a non-empty list", choices)
        # Optuna stores a categorical choice as is and hashes it for its importance plots: lists and mappings break.
        require(all(choice is None or isinstance(choice, (bool, int, float, str)) for choice in choices),
                f"{arg}.choices", "a list of numbers, strings, booleans or null (Optuna cannot store a list or "
                "mapping as one choice)", choices)
        return SearchParam(key, "categorical", choices=tuple(choices))
    low, high, log, step = spec.get("low"), spec.get("high"), bool(spec.get("log", False)), spec.get("step")
    for name, value in (("low", low), ("high", high)):
        require(is_number(value), f"{arg}.{name}", "a finite number", value)
        if spec["type"] == "int":
            require(float(value).is_integer(), f"{arg}.{name}", "an integer", value)
    require(low <= high, arg, "a non-empty range (low <= high)", [low, high])
    if log:
        require(low > 0, f"{arg}.low", "> 0 for a log range", low)
        require(step is None, f"{arg}.step", "unset for a log range", step)
    if step is not None:
        require(is_number(step) and step > 0, f"{arg}.step", "a finite number > 0", step)
        if spec["type"] == "int":
            # Optuna's int step is an int: 2.5 would be cut to 2 and 0.5 to 0 (which it refuses mid-sweep).
            require(float(step).is_integer(), f"{arg}.step", "an integer for an int range", step)
    return SearchParam(key, spec["type"], float(low), float(high), log, step)


def parse_search_space(spec: Any) -> tuple[SearchParam, ...]:
    """Check the whole ``search_space`` mapping: at least one key, each a valid :class:`SearchParam`."""
    require(isinstance(spec, dict) and len(spec) >= 1, "search_space", "a non-empty mapping of dotted config keys",
            spec)
    return tuple(parse_search_param(key, value) for key, value in spec.items())


def config_has_key(config: dict, key: str) -> bool:
    """Whether a dotted key names an entry of a (merged) config, stepping into ``init_args`` as the CLI does."""
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, dict):
            return False
        if part not in node and isinstance(node.get("init_args"), dict):
            node = node["init_args"]
        if part not in node:
            return False
        node = node[part]
    return True


def short_names(keys: list[str]) -> dict[str, str]:
    """Labels for dotted keys: the last part (``init_args`` skipped), longer suffixes where two would collide.

    ``model.reward_net.init_args.weight_decay`` becomes ``weight_decay``, unless another key also ends in
    ``weight_decay``; then both grow a part at a time (``reward_net.weight_decay``, ``model.weight_decay``)
    until they differ, or fall back to the whole key.
    """
    parts = {key: [part for part in key.split(".") if part != "init_args"] for key in keys}
    length = dict.fromkeys(keys, 1)

    def label(key: str) -> str:
        return ".".join(parts[key][-length[key]:]) if length[key] <= len(parts[key]) else key

    while True:
        labels = {key: label(key) for key in keys}
        holders: dict[str, list[str]] = {}
        for key, text in labels.items():
            holders.setdefault(text, []).append(key)
        clashing = [key for group in holders.values() if len(group) > 1 for key in group]
        if not clashing:
            return labels
        for key in clashing:
            length[key] += 1


def corner_values(space: Sequence[SearchParam]) -> list[dict[str, Any]]:
    """Settings that between them give each searched key its lowest and highest value and every one of its choices
    (``max(2, most choices)`` settings): what a sweep builds before its first trial, to meet a refused value early."""
    count = max([2, *(len(param.choices) for param in space)])
    corners = []
    for index in range(count):
        corner: dict[str, Any] = {}
        for param in space:
            if param.type == "categorical":
                corner[param.key] = param.choices[index % len(param.choices)]
            else:
                low = int(param.low) if param.type == "int" else param.low
                corner[param.key] = low if index % 2 == 0 else _grid_top(param)
        corners.append(corner)
    return corners


def _grid_top(param: SearchParam) -> int | float:
    # The highest value a numeric range's trials can sample: the top of its step grid (1 to 6 by 2 is 5; 0.1 to 0.5
    # by 0.15 is 0.4, in decimal as Optuna computes it); an unstepped float range's top is its high.
    if param.type == "int":
        step = int(param.step or 1)
        return int(param.low) + (int(param.high) - int(param.low)) // step * step
    if param.step is None:
        return param.high
    low, high, step = (decimal.Decimal(str(value)) for value in (param.low, param.high, param.step))
    return float((high - low) // step * step + low)


def override_args(values: dict[str, Any]) -> list[str]:
    """``--key=value`` command-line overrides for the CLI (values JSON-encoded so types survive)."""
    return [f"--{key}={value if isinstance(value, str) else json.dumps(value)}" for key, value in values.items()]
