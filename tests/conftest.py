"""Shared fixtures: every test works in its own folder, so tracking stores and caches never leak; and the one tiny
CartPole setup that every training test shrinks the paper's config to.

Tests take the ``tiny_cartpole`` fixture. What runs outside a test's fixtures (parametrize tables read at
collection time, module helpers other test files import) takes the same functions by name:
``from conftest import tiny_cli_args``.
"""

from __future__ import annotations

import copy
import json
import signal
import socket
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from ddt_lightning.data import GymPreferenceDataModule

REPO = Path(__file__).resolve().parents[1]
CARTPOLE = str(REPO / "configs" / "cartpole.yaml")
# The single source of the tiny CartPole data: 12 rollouts of 30 steps split 6/3/3, 60 training pairs of 5-step
# snippets in batches of 32 (the config's batch size), 20 validation and 20 test pairs.
TINY_DATA = dict(env_id="CartPole-v1", features=[0, 2], num_trajectories=12, horizon=30, snippet_length=5,
                 num_train_pairs=60, num_val_pairs=20, num_test_pairs=20, val_fraction=0.25, test_fraction=0.25,
                 batch_size=32)
TINY_EPOCHS = 2


def default_sigint() -> None:
    """``preexec_fn`` for a child that a test sends Ctrl-C: SIGINT back to its default, as a terminal's child has it.

    A child inherits an ignored SIGINT, and Python then never raises KeyboardInterrupt: a job started in the
    background by a non-interactive shell (as CI may run us) has it ignored, and so does a test worker once an
    in-process Trainer has handled a KeyboardInterrupt (Lightning then ignores SIGINT for the rest of the process).
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def tiny_data_settings(**overrides: object) -> dict:
    """The tiny data settings with ``overrides`` applied: a fresh copy, paths as strings (as a config holds them)."""
    settings = copy.deepcopy({**TINY_DATA, **overrides})
    return {key: str(value) if isinstance(value, Path) else value for key, value in settings.items()}


def tiny_config(max_epochs: int = TINY_EPOCHS, **data_overrides: object) -> dict:
    """Config keys to layer over ``configs/cartpole.yaml``: a few seconds' fit on the CPU (the config's accelerator
    is auto: a GPU where there is one), with no progress bar."""
    return {"trainer": {"accelerator": "cpu", "max_epochs": max_epochs, "enable_progress_bar": False},
            "data": {"init_args": tiny_data_settings(**data_overrides)}}


def _flags(config: dict, prefix: str = "--") -> list[str]:
    """``{"a": {"b": v}}`` as ``["--a.b=v"]``; JSON spells numbers, lists, booleans and null as the CLI reads them."""
    flags = []
    for key, value in config.items():
        if isinstance(value, dict):
            flags += _flags(value, f"{prefix}{key}.")
        else:
            flags.append(f"{prefix}{key}={value if isinstance(value, str) else json.dumps(value)}")
    return flags


def tiny_cli_args(max_epochs: int = TINY_EPOCHS, **data_overrides: object) -> list[str]:
    """:func:`tiny_config` as command-line flags: ``--trainer.accelerator=cpu ... --data.init_args.horizon=30 ...``."""
    return _flags(tiny_config(max_epochs, **data_overrides))


def tiny_cartpole_data(**overrides: object) -> GymPreferenceDataModule:
    """A ``GymPreferenceDataModule`` of the tiny settings with ``overrides``; nothing cached on disk by default."""
    from ddt_lightning.data import GymPreferenceDataModule  # torch: imported only by the tests that build data

    return GymPreferenceDataModule(**{"cache_dir": None, **tiny_data_settings(**overrides)})


class TinyCartPole:
    """The tiny CartPole factory, as the ``tiny_cartpole`` fixture hands it out."""

    data = staticmethod(tiny_cartpole_data)
    cli_args = staticmethod(tiny_cli_args)
    config = staticmethod(tiny_config)

    @property
    def settings(self) -> dict:
        """A fresh copy of the data settings."""
        return tiny_data_settings()


@pytest.fixture(scope="session")
def tiny_cartpole() -> TinyCartPole:
    """``tiny_cartpole.data(**overrides)``, ``.cli_args(max_epochs, **overrides)``, ``.config(...)``, ``.settings``."""
    return TinyCartPole()


@pytest.fixture
def in_tmp_path(tmp_path, monkeypatch):
    """Run the test inside ``tmp_path`` with no inherited MLflow URI."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return tmp_path


@pytest.fixture(autouse=True)
def restore_library_log_levels():
    """Put Lightning's and Optuna's log levels back after each test: commands run in-process set them."""
    import logging

    loggers = [logging.getLogger(name) for name in ("lightning.pytorch", "lightning.fabric", "optuna")]
    levels = [logger.level for logger in loggers]
    yield
    for logger, level in zip(loggers, levels):
        logger.setLevel(level)


def free_port() -> int:
    """A localhost port nothing listens on (the OS's pick, released at once): for a server to bind, or to find down."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


# States -10, 1 and 10 reach leaves 0, 2 and 3 of this depth-2 tree, whose hard classes there are worth 1/3, 2/3, 1.
# Snippets of these states in the step orders below earn the same hard classes, yet a float32 sum in step order (and
# the online ensemble's sparse product, 3.3333330 against 3.3333333) puts them a rounding apart: a predicted tie
# turned into a preference.
THIRDS_STATES = ((1.0, 10.0, 10.0, -10.0, -10.0), (-10.0, 10.0, 1.0, 10.0, -10.0))


def thirds_tree() -> "SoftDecisionTree":
    """A depth-2 tree over one feature with 4 reward classes over [0, 1], routing :data:`THIRDS_STATES` surely."""
    import torch

    from ddt_lightning.tree import SoftDecisionTree

    tree = SoftDecisionTree(input_dim=1, depth=2, num_classes=4, beta=1.0)
    with torch.no_grad():
        tree.nodes.weight.fill_(-1.0)  # left when x < b: the root splits at 0, node 1 at -5, node 2 at 5
        tree.nodes.bias.copy_(torch.tensor([0.0, -5.0, 5.0]))
        tree.leaf_logits.copy_(10.0 * torch.eye(4)[[1, 0, 2, 3]])  # leaf 0: class 1; leaves 2, 3: classes 2, 3
    return tree
