"""ddt-lightning: interpretable reward learning from preferences with differentiable decision trees.

The public names are imported on first use, so ``import ddt_lightning`` (and ``ddt-lightning --help``) stays
free of torch and Lightning.  ``import ddt_lightning.envs`` registers the gymnasium environments.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ddt_lightning.mlp_reward import MLPReward
    from ddt_lightning.module import DDTRewardModel
    from ddt_lightning.preference import bradley_terry_loss, preference_accuracy
    from ddt_lightning.reward_nets import RewardNet
    from ddt_lightning.tree import SoftDecisionTree

__version__ = "0.1.0"

# Each public name and the module that defines it.
_EXPORTS = {
    "DDTRewardModel": "ddt_lightning.module",
    "MLPReward": "ddt_lightning.mlp_reward",
    "RewardNet": "ddt_lightning.reward_nets",
    "SoftDecisionTree": "ddt_lightning.tree",
    "bradley_terry_loss": "ddt_lightning.preference",
    "preference_accuracy": "ddt_lightning.preference",
}

__all__ = ["DDTRewardModel", "MLPReward", "RewardNet", "SoftDecisionTree", "bradley_terry_loss", "preference_accuracy"]


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use (PEP 562)."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    """The module's attributes, the not yet imported public names included."""
    return sorted({*globals(), *_EXPORTS})
