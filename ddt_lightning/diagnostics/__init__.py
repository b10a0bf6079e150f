"""Read a trained reward network: figures, the alignment report with the true reward and, for a tree, its rules.

Figures are built on :class:`matplotlib.figure.Figure` directly (never pyplot), so they render with
the Agg canvas and need no display.
"""

from ddt_lightning.diagnostics.alignment import alignment_report, headline_metrics
from ddt_lightning.diagnostics.effective import EffectiveTree, effective_tree
from ddt_lightning.diagnostics.epic import canonicalize, epic_distance, pearson_distance
from ddt_lightning.diagnostics.held_out import HeldOutData, held_out_data
from ddt_lightning.diagnostics.markdown import report_markdown
from ddt_lightning.diagnostics.outputs import Diagnostics, write_diagnostics
from ddt_lightning.diagnostics.reliance import feature_reliance, reliance_findings
from ddt_lightning.diagnostics.rules import load_tree_json, rules_text, save_tree_json, tree_from_dict, tree_to_dict

__all__ = [
    "Diagnostics",
    "EffectiveTree",
    "HeldOutData",
    "alignment_report",
    "canonicalize",
    "effective_tree",
    "epic_distance",
    "feature_reliance",
    "headline_metrics",
    "held_out_data",
    "load_tree_json",
    "pearson_distance",
    "reliance_findings",
    "report_markdown",
    "rules_text",
    "save_tree_json",
    "tree_from_dict",
    "tree_to_dict",
    "write_diagnostics",
]
