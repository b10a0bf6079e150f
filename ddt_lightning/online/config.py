"""The online config (``configs/online_*.yaml``): read, override from the command line, check every field at once.

Importing this module imports neither torch nor SB3, so a bad config answers in a fraction of a second.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from ddt_lightning.checks import require, require_choice, require_fraction, require_int_at_least
from ddt_lightning.config_files import (
    TrackingSettings, class_config, config_section, named_class_config, read_yaml, tracking_settings,
)
from ddt_lightning.policy.config import EvalSettings, check_ppo_section

SELECTION_NAMES = {"random": "ddt_lightning.online.RandomSelection",
                   "uncertainty": "ddt_lightning.online.UncertaintySelection",
                   "disagreement": "ddt_lightning.online.DisagreementSelection"}
POLICY_REWARDS = ("tree", "ensemble_mean")
TOP_KEYS = {"seed", "rounds", "labels", "candidate_factor", "selection", "labeller", "reward_net", "fit", "data",
            "policy", "tracking", "out_dir"}
LABEL_KEYS = {"per_round", "total", "initial_share", "schedule"}
FIT_KEYS = {"steps", "lr", "weight_decay"}
POLICY_KEYS = {"timesteps", "horizon", "trajectories", "exploration", "reward", "std_bonus", "eval", "ppo"}


@dataclass(frozen=True)
class LabelSettings:
    """The label budget per round: ``per_round`` (one number or a list), or ``total`` split by ``schedule``."""

    per_round: int | list[int] | None = None
    total: int | None = None
    initial_share: float | None = None
    schedule: str = "constant"


@dataclass(frozen=True)
class PolicySettings:
    """PPO on the current learned reward, continued across rounds (``timesteps: 0``: no policy, and the pool stays
    the data module's random trajectories)."""

    timesteps: int = 0
    horizon: int = 200
    trajectories: int = 40
    exploration: float = 0.1
    reward: str = "tree"
    std_bonus: float = 0.0
    eval: EvalSettings = field(default_factory=EvalSettings)
    n_envs: int = 8
    ppo: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class OnlineConfig:
    """Everything an online config says, checked, with the command line's overrides applied."""

    path: str
    seed: int = 0
    rounds: int = 5
    labels: LabelSettings = field(default_factory=LabelSettings)
    candidate_factor: int = 20
    selection: dict[str, Any] = field(default_factory=lambda: {"class_path": SELECTION_NAMES["random"]})
    labeller: dict[str, Any] = field(default_factory=lambda: {"class_path": "ddt_lightning.online.SyntheticLabeller"})
    reward_net: dict[str, Any] = field(default_factory=dict)
    fit: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    policy: PolicySettings = field(default_factory=PolicySettings)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    out_dir: str = "online"

    def run_settings(self) -> dict[str, Any]:
        """What decides the loop's result (not tracking or the output folder): a resume must match them."""
        settings = asdict(self)
        for key in ("path", "tracking", "out_dir"):
            settings.pop(key)
        settings["policy"]["ppo"] = {key: repr(value) for key, value in self.policy.ppo.items()}
        return settings

    def budgets(self) -> list[int]:
        """The label budget of each round."""
        from ddt_lightning.online.schedule import round_budgets

        return round_budgets(self.rounds, self.labels.total, self.labels.initial_share, self.labels.schedule,
                             self.labels.per_round)


def selection_config(name: str, current: dict[str, Any]) -> dict[str, Any]:
    """The selection config for ``--selection name``: the config's own settings when it names that rule already."""
    return named_class_config(name, current, SELECTION_NAMES, "--selection")


def load_online_config(path: str | Path, **overrides: Any) -> OnlineConfig:
    """Read and check an online config; ``overrides`` (``None`` values skipped) replace its values.

    Overrides: ``rounds``, ``labels_per_round``, ``selection`` (a rule's name), ``policy_timesteps``, ``seed``,
    ``tracking_uri``, ``experiment`` and ``out_dir``.
    """
    loaded = read_yaml(path)
    given = {key: value for key, value in overrides.items() if value is not None}
    for key in loaded:
        require_choice(key, "online config key", sorted(TOP_KEYS))
    tracking = tracking_settings(loaded.get("tracking"), given.pop("tracking_uri", None), given.pop("experiment", None))
    labels = LabelSettings(**config_section(loaded, "labels", LABEL_KEYS))
    if "labels_per_round" in given:
        # The flag sets every round's budget, round 0's too, whose first tree needs labels to fit on.
        require_int_at_least(given["labels_per_round"], "--labels-per-round", 1)
        labels = LabelSettings(per_round=given.pop("labels_per_round"))
    policy_section = config_section(loaded, "policy", POLICY_KEYS)
    eval_section = policy_section.pop("eval", None) or {}
    require(isinstance(eval_section, dict) and set(eval_section) <= {"episodes", "seed"}, "policy.eval",
            "a mapping with episodes and seed", eval_section)
    n_envs, ppo = check_ppo_section(policy_section.pop("ppo", {}), "policy.ppo")
    policy = PolicySettings(eval=EvalSettings(**eval_section), n_envs=n_envs, ppo=ppo, **policy_section)
    if "policy_timesteps" in given:
        policy = replace(policy, timesteps=given.pop("policy_timesteps"))
    require("data" in loaded, "data", "a {class_path, init_args} mapping of the data module (its training split is "
            "the first pool, its val and test splits the held-out pairs)", None)
    values = {key: loaded[key] for key in ("seed", "rounds", "candidate_factor", "out_dir") if key in loaded}
    values.update({key: given.pop(key) for key in ("seed", "rounds", "out_dir") if key in given})
    config = OnlineConfig(
        path=str(path), labels=labels, policy=policy, tracking=tracking,
        selection=class_config(loaded.get("selection", {"class_path": SELECTION_NAMES["random"]}), "selection"),
        labeller=class_config(loaded.get("labeller", {"class_path": "ddt_lightning.online.SyntheticLabeller"}),
                              "labeller"),
        reward_net=config_section(loaded, "reward_net", {"depth", "num_classes", "reward_range", "reward_values",
                                                         "beta", "learn_beta"}),
        fit=config_section(loaded, "fit", FIT_KEYS), data=class_config(loaded["data"], "data"), **values)
    if "selection" in given:
        config = replace(config, selection=selection_config(given.pop("selection"), config.selection))
    check_online_config(config)
    return config


def check_online_config(config: OnlineConfig) -> None:
    """Check the fields that need no torch; the first bad one raises :class:`ConfigError`."""
    require_int_at_least(config.seed, "seed", 0)
    require_int_at_least(config.rounds, "rounds", 1)
    require_int_at_least(config.candidate_factor, "candidate_factor", 1)
    # Round 0 fits the first tree on its labels alone: with none its train split would be empty.
    first = config.budgets()[0]
    require(first >= 1, "the first round's label budget (labels)", "at least 1", first)
    policy = config.policy
    require_int_at_least(policy.timesteps, "policy.timesteps", 0)
    require_int_at_least(policy.horizon, "policy.horizon", 1)
    require_int_at_least(policy.trajectories, "policy.trajectories", 1)
    require_fraction(policy.exploration, "policy.exploration")
    require_choice(policy.reward, "policy.reward", POLICY_REWARDS)
    require(isinstance(policy.std_bonus, (int, float)) and not isinstance(policy.std_bonus, bool), "policy.std_bonus",
            "a number", policy.std_bonus)
    require(policy.reward == "ensemble_mean" or policy.std_bonus == 0, "policy.std_bonus",
            "0 unless policy.reward is ensemble_mean", policy.std_bonus)
    require_int_at_least(policy.eval.episodes, "policy.eval.episodes", 1)
