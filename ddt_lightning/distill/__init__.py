"""Distillation of a trained reward into a soft decision tree (``ddt-lightning distill``).

A teacher reward (the MLP baseline, say) is loaded with the data settings it was fit on; a
:class:`~ddt_lightning.SoftDecisionTree` student is trained on the data module's training split by a
:class:`DistillObjective` (:class:`RewardRegression` or :class:`TeacherPreferences`), then judged by its fidelity to
the teacher and by preference accuracy on the held-out pairs. Names are imported on first use, so the command's
config check imports no torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ddt_lightning.lazy import lazy_exports

if TYPE_CHECKING:
    from ddt_lightning.distill.fidelity import Fidelity, fidelity, held_out_pref_acc
    from ddt_lightning.distill.objectives import (
        DistillObjective, RewardRegression, TeacherPreferences, TrainingData, fit_student,
    )

_EXPORTS = {
    "DistillObjective": "ddt_lightning.distill.objectives",
    "Fidelity": "ddt_lightning.distill.fidelity",
    "RewardRegression": "ddt_lightning.distill.objectives",
    "TeacherPreferences": "ddt_lightning.distill.objectives",
    "TrainingData": "ddt_lightning.distill.objectives",
    "fidelity": "ddt_lightning.distill.fidelity",
    "fit_student": "ddt_lightning.distill.objectives",
    "held_out_pref_acc": "ddt_lightning.distill.fidelity",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
