"""Tiny CartPole sweeps for the sweep tests: the shipped CartPole config with conftest's tiny settings over it, so a
trial takes a few seconds.

Only trainer and data settings are overridden, and only ``model.lr``, ``model.weight_decay`` and
``model.balance_penalty`` are searched, so these sweeps do not depend on how the reward net's keys are named.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from conftest import CARTPOLE, tiny_config

SPACE = {
    "model.lr": {"type": "float", "low": 1e-3, "high": 1e-1, "log": True},
    "model.weight_decay": {"type": "float", "low": 1e-6, "high": 1e-2, "log": True},
    "model.balance_penalty": {"type": "categorical", "choices": [0.0, 0.01]},
}


def tiny_sweep_base(folder: Path, max_epochs: int = 2, test_after_fit: bool = False) -> dict:
    """The tiny fit settings, logging every step to ``folder``'s store, with one checkpoint callback."""
    config = tiny_config(max_epochs, cache_dir=folder / "cache")
    config["test_after_fit"] = test_after_fit
    config["trainer"].update({
        "log_every_n_steps": 1,
        "logger": {"class_path": "ddt_lightning.tracking.MLFlowLogger",
                   "init_args": {"experiment_name": "tiny", "tracking_uri": f"sqlite:///{folder}/mlruns/mlflow.db",
                                 "log_model": True}},
        "callbacks": [{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                       "init_args": {"monitor": "val/pref_acc", "mode": "max", "filename": "best-{epoch}"}}],
    })
    return config


def write_sweep(folder: Path, study: str, n_trials: int, pruner: dict | None = None, max_epochs: int = 2,
                grace_period: int = 30, test_after_fit: bool = False, objectives: list[dict] | None = None,
                space: dict | None = None) -> Path:
    """Write ``tiny.yaml`` and a sweep file over ``space`` (default :data:`SPACE`) on the CartPole config, with
    ``objectives`` when given (else the default objective); return the sweep file."""
    (folder / "tiny.yaml").write_text(yaml.safe_dump(tiny_sweep_base(folder, max_epochs, test_after_fit)))
    path = folder / f"{study}.yaml"
    spec = {
        "base_configs": [CARTPOLE, "tiny.yaml"], "study_name": study, "n_trials": n_trials,
        "search_space": space or SPACE,
        "sampler": {"name": "tpe", "seed": 0, "n_startup_trials": 2, "multivariate": True, "constant_liar": True},
        "pruner": pruner or {"name": "none"},
        "storage": {"heartbeat_interval": 1, "grace_period": grace_period},
        "mlflow": {"experiment_name": f"{study}-sweep"},
    }
    if objectives is not None:
        spec["objectives"] = objectives
    path.write_text(yaml.safe_dump(spec))
    return path
