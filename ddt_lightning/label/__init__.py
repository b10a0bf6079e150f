"""The labelling page (``ddt-lightning label``): a person says which of two snippets is better.

- :class:`LabelStore`: the SQLite store (WAL) of the pool, the pairs and every answer, committed at once;
- :func:`create_app`: the Flask app of the page and its JSON API;
- :func:`export_store`: the answers as the project's ``.npz``;
- :class:`StoreLabeller`: the online loop's labeller that hands a round's pairs to the page and waits.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ddt_lightning.lazy import lazy_exports

if TYPE_CHECKING:
    from ddt_lightning.label.export import export_store
    from ddt_lightning.label.labeller import StoreLabeller
    from ddt_lightning.label.server import create_app
    from ddt_lightning.label.store import LabelStore

_EXPORTS = {
    "LabelStore": "ddt_lightning.label.store",
    "StoreLabeller": "ddt_lightning.label.labeller",
    "create_app": "ddt_lightning.label.server",
    "export_store": "ddt_lightning.label.export",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
