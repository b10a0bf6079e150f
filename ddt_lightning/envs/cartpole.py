"""CartPole's limits: the one definition of when the cart and pole count as upright."""

from __future__ import annotations

import math
from typing import TypeVar

#: Largest cart position |x| inside the track (gymnasium's CartPole ends its episode beyond it).
X_LIMIT = 2.4
#: Largest pole angle |theta| in degrees (gymnasium's CartPole ends its episode beyond it).
ANGLE_LIMIT_DEG = 12.0

Value = TypeVar("Value")


def upright(position: Value, angle: Value, x_limit: float = X_LIMIT,
            angle_limit: float = math.radians(ANGLE_LIMIT_DEG)) -> Value:
    """Whether ``|position| <= x_limit`` and ``|angle| <= angle_limit`` (radians), elementwise.

    Works on floats, numpy arrays and torch tensors alike (bools, or bool arrays/tensors of the inputs' shape), so
    the fixed-horizon env and the data's labeller share this one rule.
    """
    return (abs(position) <= x_limit) & (abs(angle) <= angle_limit)
