"""The reward-network plug-in point: a small base that every learned per-state reward implements.

A :class:`RewardNet` maps flattened states ``[..., D]`` to one reward per state ``[...]``. The
LightningModule, the loss and the diagnostics see only this interface; a config picks the network
by ``class_path`` (``model.reward_net``). :class:`~ddt_lightning.tree.SoftDecisionTree` is the
project's main one.

A network records the arguments it was built with (:attr:`RewardNet.init_args`), so that
:func:`reward_net_config` can write it into a checkpoint as plain values and :func:`build_reward_net`
can build it again.
"""

from __future__ import annotations

import importlib.util
import inspect
import sys
from typing import Any

import torch
from torch import nn

from ddt_lightning.checks import ConfigError, require, require_int_at_least
from ddt_lightning.config_files import class_path_of


class RewardNet(nn.Module):
    """A learned per-state reward ``r(x)``: ``forward(states [..., D]) -> rewards [...]``.

    Subclasses implement :meth:`forward` (the soft, differentiable reward). A network whose reward
    also has a discrete "hard" reading (a tree's most probable leaf) sets ``has_hard_reward = True``
    and implements :meth:`hard_reward`; for the others the ``*_hard`` metrics are left out.

    A subclass calls ``super().__init__(input_dim)`` before anything else, and takes named arguments
    only (no ``*args``). The base then reads the arguments of the subclass's own constructor call into
    :attr:`init_args`, so no subclass lists them a second time.

    Args:
        input_dim: number of features ``D`` of one flattened state (linked from the data by the CLI).
    """

    #: Whether :meth:`hard_reward` is implemented.
    has_hard_reward: bool = False

    def __init__(self, input_dim: int) -> None:
        super().__init__()
        require_int_at_least(input_dim, "input_dim", 1)
        self.input_dim = input_dim
        #: The arguments the concrete class was constructed with, defaults filled in.
        self.init_args: dict[str, Any] = _constructor_arguments(self)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Soft reward of each state: ``[..., D] -> [...]``."""
        raise NotImplementedError(f"{type(self).__name__} must implement forward(states)")

    def hard_reward(self, states: torch.Tensor) -> torch.Tensor:
        """Discrete reward of each state: ``[..., D] -> [...]``; only where ``has_hard_reward``."""
        raise NotImplementedError(f"{type(self).__name__} has no hard reward (has_hard_reward is False)")

    def activation_bytes(self, num_states: int, training: bool) -> int:
        """Peak bytes of the intermediate tensors of one pass over ``num_states`` states.

        With ``training`` the pass is forward and backward, else a forward pass (soft and, where there is one,
        hard reward) without gradients. The memory check adds this to the parameters' memory; the base returns
        0, so a network that does not override it is checked on its parameters alone.
        """
        return 0


def _constructor_arguments(net: RewardNet) -> dict[str, Any]:
    """The arguments of the outermost ``__init__`` call now constructing ``net``, by name, defaults included."""
    # Walk out through the __init__ frames whose `self` is this very object (RewardNet's, then each subclass's):
    # the last one is the concrete class's constructor. Frames of other objects (a module building the net in its
    # own __init__) stop the walk, so their arguments never mix in.
    frame = inspect.currentframe().f_back  # RewardNet.__init__
    outermost = frame
    while frame is not None and frame.f_code.co_name == "__init__" and frame.f_code.co_argcount > 0 \
            and frame.f_locals.get(frame.f_code.co_varnames[0]) is net:
        outermost, frame = frame, frame.f_back
    local_values = outermost.f_locals
    arguments: dict[str, Any] = {}
    for name, parameter in list(inspect.signature(type(net).__init__).parameters.items())[1:]:
        if parameter.kind is inspect.Parameter.VAR_KEYWORD:
            arguments.update(local_values.get(name, {}))
        elif parameter.kind is not inspect.Parameter.VAR_POSITIONAL:
            arguments[name] = local_values.get(name, parameter.default)
    return arguments


def _plain(value: Any) -> Any:
    """``value`` with tuples as lists, as YAML and jsonargparse write them; raises TypeError for anything not plain."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, dict) and all(isinstance(key, str) for key in value):
        return {key: _plain(item) for key, item in value.items()}
    raise TypeError(type(value).__name__)


def reward_net_config(net: RewardNet) -> dict[str, Any]:
    """``{"class_path": ..., "init_args": {...}}`` of ``net``, in plain values (what a checkpoint stores).

    Raises:
        ConfigError: when a constructor argument is not a number, string, bool, None, list or dict of those
            (``torch.load(weights_only=True)`` could not read it back).
    """
    cls = type(net)
    init_args = {}
    for name, value in net.init_args.items():
        try:
            init_args[name] = _plain(value)
        except TypeError as error:
            raise ConfigError(
                f"reward_net must be built from plain values (numbers, strings, bools, None, lists, dicts) so a "
                f"checkpoint can store them but got {cls.__name__}({name}=<{error}>)."
            ) from None
    return {"class_path": class_path_of(cls), "init_args": init_args}


def _module(name: str) -> object:
    """An imported module by name; only this package's own modules are imported here if they are not yet."""
    if name not in sys.modules and (name == "ddt_lightning" or name.startswith("ddt_lightning.")):
        try:
            importlib.import_module(name)
        except ImportError:
            return None
    return sys.modules.get(name)


def _imported_class(class_path: str) -> tuple[object, str | None]:
    """The object ``class_path`` names, looked up among imported modules (and this package's own), and, when its
    own module (the path less its last name) is imported but lacks that name, a note saying so (else ``None``)."""
    parts = class_path.split(".")
    for split in range(len(parts) - 1, 0, -1):
        module_name = ".".join(parts[:split])
        found = _module(module_name)
        if found is None:
            continue
        for name in parts[split:]:
            found = getattr(found, name, None)
        # Only the class's own module lacking its last name is a typo; a package imported without the submodule
        # that holds the class is a missing import (the rule's advice).
        missing = f"module {module_name} has no {parts[-1]}" if found is None and split == len(parts) - 1 else None
        return found, missing
    return None, None


def _unfindable_package(class_path: str) -> str | None:
    """A note naming the top-level package of ``class_path`` when Python cannot find it (else ``None``): then no
    import would help. Only the top level is looked up, since finding a submodule imports its parents' code."""
    top = class_path.partition(".")[0]
    if "." not in class_path or not top.isidentifier():
        return None
    try:
        return None if importlib.util.find_spec(top) is not None else f"no module named {top!r}"
    except (ImportError, ValueError):
        return f"no module named {top!r}"


#: How a command with ``--import`` says to make a class findable (LightningCLI's commands say it another way).
IMPORT_HINT = "import it first, or name it with --import"


def imported_subclass(class_path: Any, base: type, arg: str, how_to_import: str = IMPORT_HINT) -> type:
    """The class ``class_path`` names, if it is a subclass of ``base``.

    Only modules already imported (and this package's own) are searched: a config read from a file then cannot
    make this import, or call, anything else.

    Raises:
        ConfigError: for a class path that names no imported subclass of ``base``.
    """
    cls, missing = _imported_class(class_path) if isinstance(class_path, str) else (None, None)
    if cls is None and missing is None and isinstance(class_path, str):
        missing = _unfindable_package(class_path)
    if cls is not None and not (isinstance(cls, type) and issubclass(cls, base)):
        found = f"a class, not a {base.__name__} subclass" if isinstance(cls, type) else \
            f"an object of type {type(cls).__name__}, not a class"
        raise ConfigError(f"{arg} must be a {base.__name__} subclass but got {class_path!r} ({found}).")
    if missing is not None:  # a typo, or a package that is not installed: no import would help, so none is advised
        raise ConfigError(f"{arg} must be a {base.__name__} subclass in an imported module but got {class_path!r} "
                          f"({missing}).")
    require(isinstance(cls, type) and issubclass(cls, base), arg,
            f"a {base.__name__} subclass whose module is imported ({how_to_import})",
            class_path)
    return cls


def reward_net_class(config: dict[str, Any], arg: str = "reward_net",
                     how_to_import: str = IMPORT_HINT) -> type[RewardNet]:
    """The class a :func:`reward_net_config` names, if it is a :class:`RewardNet` subclass (:func:`imported_subclass`).

    Raises:
        ConfigError: for a class path that names no imported RewardNet subclass.
    """
    return imported_subclass(config.get("class_path"), RewardNet, f"{arg}.class_path", how_to_import)


def build_reward_net(config: dict[str, Any], arg: str = "reward_net") -> RewardNet:
    """The network a :func:`reward_net_config` describes, built afresh (untrained) by :func:`reward_net_class`."""
    return reward_net_class(config, arg)(**(config.get("init_args") or {}))
