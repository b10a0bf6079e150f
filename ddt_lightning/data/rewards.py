"""Ground-truth rewards that label preferences; pluggable by ``class_path`` in a config."""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from typing import Any

import torch

from ddt_lightning.config_files import class_path_of
from ddt_lightning.envs.cartpole import ANGLE_LIMIT_DEG, X_LIMIT, upright


class TrueReward(ABC):
    """Per-step ground-truth reward of raw environment observations, used only to label and evaluate.

    ``env_ids`` names the gymnasium envs whose observations it reads (``None``: any); data rolled out in another env
    refuse it, since its observation indices would mean something else there.
    """

    env_ids: tuple[str, ...] | None = None

    def __new__(cls, *args: Any, **kwargs: Any) -> TrueReward:
        # The constructor's arguments are kept, so that a labeller built in Python is saved as the same plain
        # {class_path, init_args} a config holds (a checkpoint must not pickle objects); no subclass repeats them.
        instance = super().__new__(cls)
        if cls.__init__ is object.__init__:
            # No constructor of its own: no settings (object's (*args, **kwargs) would be recorded as two, and nest
            # one level deeper each time the config is built again).
            instance._init_args = {}
            return instance
        try:
            bound = inspect.signature(cls.__init__).bind(instance, *args, **kwargs)
        except TypeError:
            bound = None  # __init__ raises the caller's error itself
        else:
            bound.apply_defaults()
        instance._init_args = None if bound is None else dict(list(bound.arguments.items())[1:])
        return instance

    def class_config(self) -> dict[str, Any]:
        """``{"class_path", "init_args"}`` of this labeller, as a config (and a checkpoint) holds it."""
        return {"class_path": class_path_of(type(self)), "init_args": dict(self._init_args or {})}

    @abstractmethod
    def __call__(self, obs: torch.Tensor, env_reward: torch.Tensor) -> torch.Tensor:
        """Reward ``[...]`` from raw observations ``[..., F_raw]`` and the env's own rewards ``[...]``.

        Any leading shape: the rollouts pass ``[N, T, F_raw]``, the diagnostics a flat ``[G, F_raw]`` of states and
        the policy env one ``[F_raw]`` step, so index the last dimension (``obs[..., i]``).
        """

    def observation_indices(self) -> tuple[int, ...] | None:
        """Raw observation indices the reward reads, or ``None`` when unknown or it needs the env's reward."""
        return None

    def __repr__(self) -> str:
        settings = ", ".join(f"{key}={value!r}" for key, value in vars(self).items() if not key.startswith("_"))
        return f"{type(self).__name__}({settings})"


class EnvReward(TrueReward):
    """The environment's own step reward (for CartPole: 1 until the pole first falls, then 0)."""

    def __call__(self, obs: torch.Tensor, env_reward: torch.Tensor) -> torch.Tensor:
        """Return the env's reward unchanged."""
        return env_reward.float()


class CartPoleUprightReward(TrueReward):
    """The paper's CartPole labeller: 1 while ``|x| <= x_limit`` and ``|theta| <= angle_limit_deg``, else 0.

    The rule is :func:`ddt_lightning.envs.cartpole.upright`, which the fixed-horizon CartPole scores with too.

    Args:
        x_limit: largest allowed cart position (the env's 2.4).
        angle_limit_deg: largest allowed pole angle in degrees (the env's 12).
        position_index: index of the cart position in the raw observation.
        angle_index: index of the pole angle (radians, not wrapped) in the raw observation.
    """

    env_ids = ("CartPole-v0", "CartPole-v1", "ddt_lightning/FixedHorizonCartPole-v0")

    def __init__(
        self, x_limit: float = X_LIMIT, angle_limit_deg: float = ANGLE_LIMIT_DEG, position_index: int = 0,
        angle_index: int = 2,
    ) -> None:
        self.x_limit = x_limit
        self.angle_limit = math.radians(angle_limit_deg)
        self.position_index = position_index
        self.angle_index = angle_index

    def observation_indices(self) -> tuple[int, ...]:
        """The cart position and pole angle indices."""
        return (self.position_index, self.angle_index)

    def __call__(self, obs: torch.Tensor, env_reward: torch.Tensor) -> torch.Tensor:
        """Return 1.0 where the cart and pole are within their limits."""
        return upright(obs[..., self.position_index], obs[..., self.angle_index], self.x_limit,
                       self.angle_limit).float()
