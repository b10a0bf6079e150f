"""Use a learned reward in your own RL code: load it, put it in an env in place of the env's reward, or export it.

- :func:`load_reward`: a checkpoint path or an MLflow run id -> :class:`LearnedReward` (the net and the data's
  feature map of raw observations);
- :class:`LearnedRewardWrapper` (gymnasium) and :class:`LearnedRewardVecEnvWrapper` (stable-baselines3): the
  learned reward of the state each action was taken in replaces the env's, which stays in ``info["env_reward"]``;
- :func:`export`: a TorchScript file, raw observations in and rewards out, that needs only torch.

Names are imported on first use, so the loader does not import stable-baselines3. (The exporter lives in
:mod:`ddt_lightning.reward.torchscript`: a submodule named ``export`` would shadow the function.)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ddt_lightning.lazy import lazy_exports

if TYPE_CHECKING:
    from ddt_lightning.reward.loading import LearnedReward, load_reward
    from ddt_lightning.reward.torchscript import export
    from ddt_lightning.reward.wrappers import LearnedRewardVecEnvWrapper, LearnedRewardWrapper

_EXPORTS = {
    "LearnedReward": "ddt_lightning.reward.loading",
    "load_reward": "ddt_lightning.reward.loading",
    "LearnedRewardWrapper": "ddt_lightning.reward.wrappers",
    "LearnedRewardVecEnvWrapper": "ddt_lightning.reward.wrappers",
    "export": "ddt_lightning.reward.torchscript",
}

__all__ = ["LearnedReward", "LearnedRewardVecEnvWrapper", "LearnedRewardWrapper", "export", "load_reward"]


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
