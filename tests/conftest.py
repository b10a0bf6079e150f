"""Shared fixtures: every test works in its own folder, so tracking stores and caches never leak."""

import pytest


@pytest.fixture
def in_tmp_path(tmp_path, monkeypatch):
    """Run the test inside ``tmp_path`` with no inherited MLflow URI."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return tmp_path
