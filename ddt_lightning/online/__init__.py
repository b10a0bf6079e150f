"""Active query selection and the online preference loop (``ddt-lightning online``).

Each round collects trajectories (the data module's random ones, then the current policy's), proposes candidate
pairs without looking at any reward, chooses the ones to label (a :class:`QuerySelector`), asks a
:class:`Labeller`, and refits the tree, warm-started, on every label so far. Names are imported on first use, so
the command's config check imports neither torch nor SB3.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ddt_lightning.lazy import lazy_exports

if TYPE_CHECKING:
    from ddt_lightning.online.ensemble import TreeEnsemble
    from ddt_lightning.online.labellers import Labeller, SyntheticLabeller
    from ddt_lightning.online.policy import EnsembleMeanReward
    from ddt_lightning.online.queries import Queries
    from ddt_lightning.online.schedule import round_budgets
    from ddt_lightning.online.selection import (
        DisagreementSelection, Predictions, QuerySelector, RandomSelection, UncertaintySelection,
    )

_EXPORTS = {
    "DisagreementSelection": "ddt_lightning.online.selection",
    "EnsembleMeanReward": "ddt_lightning.online.policy",
    "Labeller": "ddt_lightning.online.labellers",
    "Predictions": "ddt_lightning.online.selection",
    "Queries": "ddt_lightning.online.queries",
    "QuerySelector": "ddt_lightning.online.selection",
    "RandomSelection": "ddt_lightning.online.selection",
    "SyntheticLabeller": "ddt_lightning.online.labellers",
    "TreeEnsemble": "ddt_lightning.online.ensemble",
    "UncertaintySelection": "ddt_lightning.online.selection",
    "round_budgets": "ddt_lightning.online.schedule",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
