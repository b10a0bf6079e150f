"""Public names imported on first use (PEP 562), so importing a package stays free of torch and Lightning."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(package: str, namespace: dict[str, Any], exports: dict[str, str]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` whose public ``exports`` (name -> module) load on first use.

    ``namespace`` is the package's ``globals()``: an imported name is stored there, so later lookups skip
    ``__getattr__``.
    """

    def __getattr__(name: str) -> Any:
        """Import a public name from its module on first use."""
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(exports[name]), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        """The module's attributes, the not yet imported public names included."""
        return sorted({*namespace, *exports})

    return __getattr__, __dir__
