"""ddt-lightning: interpretable reward learning from preferences with differentiable decision trees.

The public names are imported on first use, so ``import ddt_lightning`` (and ``ddt-lightning --help``) stays
free of torch and Lightning.  ``import ddt_lightning.envs`` registers the gymnasium environments.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ddt_lightning.lazy import lazy_exports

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


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
