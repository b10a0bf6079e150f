"""Argument checks that fail with one line: ``"<arg> must be <rule> but got <value>."``."""

from __future__ import annotations

import functools
import math
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch is imported only where a tensor is checked, so a config error answers fast
    import torch


class ConfigError(ValueError):
    """A user's setting or input file is invalid; the CLI prints its one-line message and exits non-zero."""


def exit_2_on_config_error(command: Callable[[list[str]], int]) -> Callable[[list[str]], int]:
    """Wrap a command's ``main(argv)``: a :class:`ConfigError` prints one ``error:`` line on stderr and returns 2."""

    @functools.wraps(command)
    def main(argv: list[str]) -> int:
        try:
            return command(argv)
        except ConfigError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2

    return main


def require(condition: bool, arg: str, rule: str, value: Any) -> None:
    """Raise ``ConfigError("<arg> must be <rule> but got <value>.")`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"{arg} must be {rule} but got {value!r}.")


def first_line(error: BaseException) -> str:
    """The first line of an exception's message, or its type's name when the message is empty: the reason a one-line
    ``ConfigError`` quotes."""
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def require_all(ok: torch.Tensor, values: torch.Tensor, arg: str, rule: str) -> None:
    """Require ``ok`` (a mask over ``values``) everywhere; the error counts the values that break ``rule`` and shows
    the first three."""
    if not bool(ok.all()):
        bad = values[~ok]
        raise ConfigError(f"{arg} must be {rule} but got {bad.numel()} that are not, the first "
                          f"{bad[:3].tolist()}.")


def is_number(value: Any) -> bool:
    """Whether ``value`` is a finite int or float (a bool is not a number here)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def is_integer(value: Any) -> bool:
    """Whether ``value`` is an int (a bool is not an integer here)."""
    return isinstance(value, int) and not isinstance(value, bool)


def require_int_at_least(value: Any, arg: str, minimum: int) -> None:
    """Require an integer (not a bool) that is at least ``minimum``."""
    require(
        is_integer(value) and value >= minimum,
        arg,
        f"an integer >= {minimum}",
        value,
    )


def require_positive(value: Any, arg: str) -> None:
    """Require a finite number greater than zero."""
    require(
        is_number(value) and value > 0,
        arg,
        "a finite number > 0",
        value,
    )


def require_non_negative(value: Any, arg: str) -> None:
    """Require a finite number at least zero (an infinite weight decay or penalty only turns training to NaN)."""
    require(is_number(value) and value >= 0, arg, "a number >= 0", value)


def require_fraction(value: Any, arg: str, *, open_right: bool = False) -> None:
    """Require a number in [0, 1] (or [0, 1) when ``open_right``)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= value and (
        value < 1 if open_right else value <= 1
    )
    require(ok, arg, "in [0, 1)" if open_right else "in [0, 1]", value)


def require_choice(value: Any, arg: str, choices: Iterable[str]) -> None:
    """Require ``value`` to be one of ``choices``."""
    choices = tuple(choices)
    require(value in choices, arg, f"one of {{{', '.join(repr(c) for c in choices)}}}", value)


def relative_path_note(path: str | Path) -> str:
    """`` (a relative path is read from the current folder, <cwd>)`` for a relative ``path``, else nothing."""
    # A checkpoint keeps its data's paths as they were given, so a relative one breaks when read from elsewhere.
    return "" if Path(path).is_absolute() else f" (a relative path is read from the current folder, {Path.cwd()})"


def require_writable_folder(path: str | Path, arg: str) -> Path:
    """Create the folder ``path`` (and its parents) when missing, and require that files can be written in it.

    Made, not only looked at: whether a path can be made depends on its file system (``/proc`` refuses even root).
    """
    rule = "a folder that can be created and written in"
    require(isinstance(path, (str, Path)) and str(path) != "", arg, rule, path)
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise ConfigError(f"{arg} must be {rule} but got {str(path)!r} ({reason}).") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"{arg} must be {rule} but got {str(path)!r} (no write permission).")
    return folder


def port_in_use(host: str, port: int, arg: str, error: OSError, any_port: bool = False) -> ConfigError:
    """The one-line error of an address a server cannot bind (``any_port``: the flag takes 0 for any free port)."""
    hint = " (0: any free one)" if any_port else ""
    return ConfigError(f"{arg} must be a free port on {host}{hint} but got {port} ({error.strerror}).")


def require_free_port(host: str, port: int, arg: str, any_port: bool = False) -> None:
    """Bind ``host:port`` once and let it go, as a server will (with ``SO_REUSEADDR``: a port left in TIME_WAIT by a
    server just stopped is free); ``ConfigError`` when another program holds it. Port 0 is any free one."""
    import socket

    if port == 0:
        return
    family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as error:
            raise port_in_use(host, port, arg, error, any_port) from None


def require_finite(tensor: torch.Tensor, arg: str) -> None:
    """Require every entry of a tensor to be finite (no NaN or inf)."""
    import torch

    # A finite sum proves every entry finite without isfinite's tensor-sized temporaries (MNIST states are 200 MB).
    finite = not tensor.is_floating_point() or bool(torch.isfinite(tensor.sum())) or bool(torch.isfinite(tensor).all())
    if not finite:
        bad = int((~torch.isfinite(tensor)).sum())
        raise ConfigError(f"{arg} must be finite (no NaN or inf) but got {bad} non-finite values.")
