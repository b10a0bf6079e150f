"""ddt-lightning: interpretable reward learning from preferences with differentiable decision trees."""

import ddt_lightning.envs  # noqa: F401  (registers the gymnasium environments)
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.preference import bradley_terry_loss, preference_accuracy
from ddt_lightning.tree import SoftDecisionTree

__all__ = ["DDTRewardModel", "SoftDecisionTree", "bradley_terry_loss", "preference_accuracy"]
__version__ = "0.1.0"
