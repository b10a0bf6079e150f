"""Shared fixtures: every test works in its own folder, so tracking stores and caches never leak."""

import pytest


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
