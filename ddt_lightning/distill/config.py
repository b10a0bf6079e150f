"""The distill config (``configs/distill_*.yaml``): read, override from the command line, check every field at once.

Importing this module imports no torch, so a bad config answers in a fraction of a second.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from ddt_lightning.checks import require_choice, require_int_at_least, require_non_negative, require_positive
from ddt_lightning.config_files import (
    TrackingSettings, class_config, config_section, named_class_config, read_yaml, tracking_settings,
)

#: The objectives by the name ``--objective`` takes.
OBJECTIVE_NAMES = {"regression": "ddt_lightning.distill.RewardRegression",
                   "preferences": "ddt_lightning.distill.TeacherPreferences"}
TOP_KEYS = {"seed", "objective", "student", "fit", "data", "tracking"}
STUDENT_KEYS = {"depth", "num_classes", "reward_range", "reward_values", "beta", "learn_beta"}
FIT_KEYS = {"steps", "lr", "weight_decay", "batch_size", "threads"}


@dataclass(frozen=True)
class FitSettings:
    """The student's training: ``steps`` Adam steps over full batches (``batch_size: null``) or mini-batches of
    ``batch_size`` items (states for regression, pairs for preferences), on ``threads`` CPU threads (``null``:
    torch's default)."""

    steps: int = 3000
    lr: float = 0.01
    weight_decay: float = 0.0
    batch_size: int | None = None
    threads: int | None = 1


@dataclass(frozen=True)
class DistillConfig:
    """Everything a distill config says, checked, with the command line's overrides applied.

    ``data`` is ``None`` to distil on the data the teacher was fit on (its checkpoint carries their settings).
    """

    path: str
    seed: int = 0
    objective: dict[str, Any] = field(default_factory=lambda: {"class_path": OBJECTIVE_NAMES["preferences"],
                                                               "init_args": {}})
    student: dict[str, Any] = field(default_factory=dict)
    fit: FitSettings = field(default_factory=FitSettings)
    data: dict[str, Any] | None = None
    tracking: TrackingSettings = field(default_factory=TrackingSettings)

    @property
    def objective_name(self) -> str:
        """The objective's class name (``RewardRegression``, ``TeacherPreferences``, ...)."""
        return self.objective["class_path"].rpartition(".")[2]

    def params(self) -> dict[str, Any]:
        """The settings as flat MLflow params (``objective``, ``student.depth``, ``fit.lr``, ...)."""
        flat = {"seed": self.seed, "objective": self.objective_name, "data": "teacher's" if self.data is None
                else self.data["class_path"].rpartition(".")[2]}
        flat.update({f"objective.{key}": value for key, value in self.objective["init_args"].items()})
        flat.update({f"student.{key}": value for key, value in self.student.items()})
        flat.update({f"fit.{key}": value for key, value in asdict(self.fit).items()})
        return flat


def objective_config(name: str, current: dict[str, Any]) -> dict[str, Any]:
    """The objective for ``--objective name``: the config's own settings when it names that objective already."""
    return named_class_config(name, current, OBJECTIVE_NAMES, "--objective")


def load_distill_config(path: str | Path, **overrides: Any) -> DistillConfig:
    """Read and check a distill config; ``overrides`` (``None`` values skipped) replace its values.

    Overrides: ``objective`` (a name of :data:`OBJECTIVE_NAMES`), ``steps``, ``seed``, ``tracking_uri`` and
    ``experiment``.
    """
    loaded = read_yaml(path)
    given = {key: value for key, value in overrides.items() if value is not None}
    for key in loaded:
        require_choice(key, "distill config key", sorted(TOP_KEYS))
    tracking = tracking_settings(loaded.get("tracking"), given.pop("tracking_uri", None), given.pop("experiment", None))
    fit = FitSettings(**config_section(loaded, "fit", FIT_KEYS))
    if "steps" in given:
        fit = replace(fit, steps=given.pop("steps"))
    data = loaded.get("data")
    config = DistillConfig(
        path=str(path), seed=given.pop("seed", loaded.get("seed", 0)), fit=fit, tracking=tracking,
        objective=class_config(loaded.get("objective", {"class_path": OBJECTIVE_NAMES["preferences"]}), "objective"),
        student=config_section(loaded, "student", STUDENT_KEYS),
        data=None if data is None else class_config(data, "data"))
    if "objective" in given:
        config = replace(config, objective=objective_config(given.pop("objective"), config.objective))
    check_distill_config(config)
    return config


def check_distill_config(config: DistillConfig) -> None:
    """Check the fields that need no torch; the first bad one raises :class:`~ddt_lightning.checks.ConfigError`."""
    require_int_at_least(config.seed, "seed", 0)
    fit = config.fit
    require_int_at_least(fit.steps, "fit.steps", 1)
    require_positive(fit.lr, "fit.lr")
    require_non_negative(fit.weight_decay, "fit.weight_decay")
    if fit.batch_size is not None:
        require_int_at_least(fit.batch_size, "fit.batch_size", 1)
    if fit.threads is not None:
        require_int_at_least(fit.threads, "fit.threads", 1)
