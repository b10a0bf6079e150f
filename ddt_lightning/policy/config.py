"""The policy config (``configs/policy_*.yaml``): read, override from the command line, check every field at once.

Two methods: ``ppo`` trains SB3 PPO policies on a gymnasium env's learned reward; ``planning`` plans exactly on
the MNIST gridworld's learned per-cell reward. Importing this module imports neither torch nor SB3, so a bad
config answers in a fraction of a second.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from ddt_lightning.checks import is_integer, is_number, require, require_choice, require_int_at_least, require_positive
from ddt_lightning.config_files import TrackingSettings, read_yaml, tracking_settings

METHODS = ("ppo", "planning")
VARIANTS = ("true", "soft", "hard", "mlp")
PLANNING_VARIANTS = ("soft", "hard")
STARTS = ("standard", "side")
# Every PPO constructor argument the config may set (tests check that each is one of SB3 PPO's); n_envs is not
# PPO's, it sizes the DummyVecEnv.
PPO_KEYS = ("policy", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range", "clip_range_vf",
            "normalize_advantage", "ent_coef", "vf_coef", "max_grad_norm", "learning_rate", "use_sde",
            "sde_sample_freq", "target_kl", "stats_window_size", "policy_kwargs", "device")
SCHEDULED = ("learning_rate", "clip_range", "clip_range_vf")


# SB3 takes these as given and fails (or trains wrongly) only once training runs: each is checked as the config is
# read. The PPO built from the settings before any run catches what SB3's constructor refuses (policy, kwargs).
PPO_RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "n_steps": (lambda v: is_integer(v) and v >= 1, "an integer >= 1"),
    "batch_size": (lambda v: is_integer(v) and v >= 1, "an integer >= 1"),
    "n_epochs": (lambda v: is_integer(v) and v >= 1, "an integer >= 1"),
    "gamma": (lambda v: is_number(v) and 0 < v <= 1, "a number in (0, 1]"),
    "gae_lambda": (lambda v: is_number(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "ent_coef": (lambda v: is_number(v) and v >= 0, "a number >= 0"),
    "vf_coef": (lambda v: is_number(v) and v >= 0, "a number >= 0"),
    "max_grad_norm": (lambda v: is_number(v) and v > 0, "a finite number > 0"),
    "target_kl": (lambda v: v is None or (is_number(v) and v > 0), "null or a number > 0"),
    "stats_window_size": (lambda v: is_integer(v) and v >= 1, "an integer >= 1"),
    "sde_sample_freq": (lambda v: is_integer(v) and v >= -1, "an integer >= -1 (-1: once per rollout)"),
    "normalize_advantage": (lambda v: isinstance(v, bool), "true or false"),
    "use_sde": (lambda v: isinstance(v, bool), "true or false"),
}
PPO_TOP_KEYS = {"method", "horizon", "start", "variants", "seeds", "timesteps", "workers", "eval", "ppo", "tracking"}
PLANNING_TOP_KEYS = {"method", "grids", "seed", "horizon", "variants", "tracking"}


@dataclass(frozen=True)
class LinearSchedule:
    """A value that goes linearly from ``start`` (first update) to ``end`` (last), as the RL zoo's ``lin_<x>``."""

    start: float
    end: float = 0.0

    def build(self) -> Any:
        """SB3's schedule of progress remaining (1 -> 0); imports SB3."""
        from stable_baselines3.common.utils import LinearSchedule as SB3LinearSchedule

        return SB3LinearSchedule(self.start, self.end, end_fraction=1.0)


def build_ppo_arguments(ppo: dict[str, Any]) -> dict[str, Any]:
    """PPO's keyword arguments from a checked ``ppo`` section, schedules built (imports SB3 when there is one)."""
    return {key: value.build() if isinstance(value, LinearSchedule) else value for key, value in ppo.items()}


@dataclass(frozen=True)
class EvalSettings:
    """Deterministic evaluation: ``episodes`` per seed; episode ``i`` resets with seed ``seed + i``."""

    episodes: int = 20
    seed: int = 10_000


@dataclass(frozen=True)
class PPOConfig:
    """Everything a ``method: ppo`` config says, checked, with the command line's overrides applied."""

    path: str
    horizon: int = 200
    start: str = "standard"
    variants: tuple[str, ...] = ("true", "soft", "hard")
    seeds: int = 5
    timesteps: int = 100_000
    workers: int = 1
    eval: EvalSettings = field(default_factory=EvalSettings)
    n_envs: int = 8
    ppo: dict[str, Any] = field(default_factory=dict)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    method: str = "ppo"

    @property
    def training_seeds(self) -> tuple[int, ...]:
        """The seeds of PPO and of its training envs' first resets (env ``i`` of seed ``s`` resets with ``s + i``)."""
        return tuple(range(self.seeds))

    def ppo_arguments(self) -> dict[str, Any]:
        """PPO's keyword arguments, schedules built (imports SB3 when there is a schedule)."""
        return build_ppo_arguments(self.ppo)

    def run_settings(self) -> dict[str, Any]:
        """What decides a run's result (not ``workers`` or tracking), as plain values: a resume must match them."""
        settings = asdict(self)
        for key in ("path", "workers", "tracking", "seeds", "variants"):
            settings.pop(key)
        return _plain(settings)


@dataclass(frozen=True)
class PlanningConfig:
    """Everything a ``method: planning`` config says (the MNIST gridworld), checked."""

    path: str
    grids: int = 100
    seed: int = 0
    horizon: int | None = None
    variants: tuple[str, ...] = PLANNING_VARIANTS
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    method: str = "planning"


def _plain(value: Any) -> Any:
    """Tuples as lists, so settings compare equal to their JSON round trip."""
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    return value


def parse_variants(text: str) -> tuple[str, ...]:
    """``"true,soft,hard"`` -> ``("true", "soft", "hard")`` (spaces ignored)."""
    return tuple(part.strip() for part in text.split(",") if part.strip())


def _variant_names(variants: list[Any]) -> tuple[Any, ...]:
    """The config's variants; YAML reads an unquoted ``true`` as a boolean, which here names the true variant."""
    return tuple("true" if variant is True else variant for variant in variants)


def _schedule(key: str, value: Any, name: str = "ppo") -> float | LinearSchedule | None:
    """A number, ``null`` (clip_range_vf only) or ``{schedule: linear, start: x, end: y}``."""
    if value is None and key == "clip_range_vf":
        return None
    if isinstance(value, dict):
        require(value.get("schedule") == "linear" and set(value) <= {"schedule", "start", "end"} and "start" in value,
                f"{name}.{key}", "a number or {schedule: linear, start: <number>, end: <number>}", value)
        start, end = value["start"], value.get("end", 0.0)
        require_positive(start, f"{name}.{key}.start")
        require(isinstance(end, (int, float)) and not isinstance(end, bool) and 0 <= end <= start,
                f"{name}.{key}.end", f"a number in [0, start = {start}]", end)
        return LinearSchedule(float(start), float(end))
    require_positive(value, f"{name}.{key}")
    return float(value)


def check_ppo_section(section: Any, name: str = "ppo") -> tuple[int, dict[str, Any]]:
    """``(n_envs, PPO arguments)`` of a ``ppo`` section (``name``: where it sits in the config, for errors)."""
    require(isinstance(section, dict), name, "a mapping of PPO settings", section)
    section = dict(section)
    n_envs = section.pop("n_envs", 8)
    require_int_at_least(n_envs, f"{name}.n_envs", 1)
    for key in section:
        require_choice(key, f"{name} key", ("n_envs", *PPO_KEYS))
    arguments = {}
    for key, value in section.items():
        if key in SCHEDULED:
            arguments[key] = _schedule(key, value, name)
        else:
            if key in PPO_RULES:
                holds, rule = PPO_RULES[key]
                require(holds(value), f"{name}.{key}", rule, value)
            arguments[key] = value
    if "batch_size" in arguments:
        rollout = n_envs * arguments.get("n_steps", 2048)
        require(arguments["batch_size"] <= rollout, f"{name}.batch_size", f"<= n_envs * n_steps = {rollout}",
                arguments["batch_size"])
    return n_envs, arguments


def load_policy_config(path: str | Path, **overrides: Any) -> PPOConfig | PlanningConfig:
    """Read and check a policy config; ``overrides`` (``None`` values skipped) replace its top-level values.

    Overrides: ``seeds``, ``timesteps``, ``variants`` (a tuple), ``start``, ``workers`` (ppo); ``tracking_uri`` and
    ``experiment`` (both).
    """
    loaded = read_yaml(path)
    given = {key: value for key, value in overrides.items() if value is not None}
    method = loaded.get("method", "ppo")
    require_choice(method, "method", METHODS)
    tracking = tracking_settings(loaded.get("tracking"), given.pop("tracking_uri", None), given.pop("experiment", None))
    if method == "planning":
        return _planning_config(str(path), loaded, given, tracking)
    for key in loaded:
        require_choice(key, "policy config key", sorted(PPO_TOP_KEYS))
    values = {key: loaded[key] for key in ("horizon", "start", "seeds", "timesteps", "workers") if key in loaded}
    if "variants" in loaded:
        require(isinstance(loaded["variants"], list), "variants", "a list of variants", loaded["variants"])
        values["variants"] = _variant_names(loaded["variants"])
    values.update(given)
    config = PPOConfig(path=str(path), tracking=tracking, **values)
    eval_section = loaded.get("eval") or {}
    require(isinstance(eval_section, dict) and set(eval_section) <= {"episodes", "seed"}, "eval",
            "a mapping with episodes and seed", eval_section)
    n_envs, arguments = check_ppo_section(loaded.get("ppo", {}))
    config = replace(config, eval=EvalSettings(**eval_section), n_envs=n_envs, ppo=arguments)
    check_ppo_config(config)
    return config


def _planning_config(path: str, loaded: dict[str, Any], given: dict[str, Any],
                     tracking: TrackingSettings) -> PlanningConfig:
    for key in loaded:
        require_choice(key, "planning config key", sorted(PLANNING_TOP_KEYS))
    for flag in ("seeds", "timesteps", "start", "workers"):
        require(flag not in given, f"--{flag}", "left out with a planning config (it trains no policy)",
                given.get(flag))
    values = {key: loaded[key] for key in ("grids", "seed", "horizon") if key in loaded}
    variants = given.pop("variants", None) or _variant_names(loaded.get("variants", list(PLANNING_VARIANTS)))
    config = PlanningConfig(path=path, tracking=tracking, variants=tuple(variants), **values)
    require_int_at_least(config.grids, "grids", 1)
    require_int_at_least(config.seed, "seed", 0)
    if config.horizon is not None:
        require_int_at_least(config.horizon, "horizon", 1)
    _check_variants(config.variants, PLANNING_VARIANTS)
    require("soft" in config.variants, "variants", "a list with soft (the plan is made on the soft reward)",
            list(config.variants))
    return config


def _check_variants(variants: tuple[str, ...], allowed: tuple[str, ...]) -> None:
    require(len(variants) >= 1, "variants", "a non-empty list", list(variants))
    for variant in variants:
        require_choice(variant, "variants", allowed)
    require(len(set(variants)) == len(variants), "variants", "a list without repeats", list(variants))


def check_ppo_config(config: PPOConfig) -> None:
    """Check every field of a PPO config; the first bad one raises :class:`ConfigError`."""
    _check_variants(config.variants, VARIANTS)
    require_int_at_least(config.seeds, "seeds", 1)
    require_int_at_least(config.timesteps, "timesteps", 1)
    require_int_at_least(config.horizon, "horizon", 1)
    require_int_at_least(config.workers, "workers", 1)
    require_choice(config.start, "start", STARTS)
    require_int_at_least(config.eval.episodes, "eval.episodes", 1)
    # PPO seeds the training envs' first resets with seed + i (DummyVecEnv); later resets draw from those envs'
    # own generators. Evaluation episodes must start from seeds none of those used.
    first_free = config.seeds - 1 + config.n_envs
    seed = config.eval.seed
    require(isinstance(seed, int) and not isinstance(seed, bool) and seed >= first_free, "eval.seed",
            f"an integer >= {first_free} (past the training envs' reset seeds 0..{first_free - 1})", seed)
