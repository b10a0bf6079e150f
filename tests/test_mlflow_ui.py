"""The MLflow UI, as a person uses it: runs, a sweep's children under its parent, compare view, artifacts.

The project's link to an experiment opens on its runs table (model-training mode), not on the GenAI trace
onboarding, without touching the UI's mode toggle.

Two fits and a small sweep go into a temporary store; ``mlflow server`` serves it on 127.0.0.1; headless
Chromium (Debian's package) driven by Playwright clicks through the UI. Screenshots are saved under
``test-artifacts/mlflow-ui/`` (or ``$DDT_TEST_ARTIFACTS``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import yaml
from mlflow import MlflowClient

from conftest import CARTPOLE, REPO, free_port, tiny_cli_args, tiny_config
from ddt_lightning.cli import cli_main
from ddt_lightning.tracking import experiment_ui_url

pytestmark = pytest.mark.slow
SCREENSHOTS = Path(os.environ.get("DDT_TEST_ARTIFACTS", REPO / "test-artifacts")) / "mlflow-ui"
# The GenAI mode's first screen, where MLflow's UI opens an experiment by default.
TRACE_ONBOARDING = "Send your first trace"
BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium_path() -> str:
    """Debian's Chromium; skip outside CI when it is truly absent, fail in CI (where .ci/run installs it)."""
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("Chromium is missing in CI: .ci/run must apt-get install chromium")
        pytest.skip("Chromium is not installed (apt-get install chromium) so the MLflow UI cannot be tested")
    return path


def fill_store(folder: Path) -> str:
    """Two fits and a 3-trial sweep into ``folder/mlruns``; returns the store's URI."""
    uri = f"sqlite:///{folder}/mlruns/mlflow.db"
    for depth in ("1", "2"):
        cli_main(["fit", "--config", CARTPOLE, *tiny_cli_args(cache_dir=folder / "cache"),
                  "--trainer.logger.init_args.tracking_uri", uri, "--model.reward_net.init_args.depth", depth])
    tiny = tiny_config(cache_dir=folder / "cache")
    tiny["trainer"]["logger"] = {"init_args": {"tracking_uri": uri}}
    (folder / "tiny.yaml").write_text(yaml.safe_dump(tiny))
    (folder / "sweep.yaml").write_text(yaml.safe_dump({
        "base_configs": [CARTPOLE, "tiny.yaml"], "study_name": "ui-sweep", "n_trials": 3,
        "search_space": {"model.reward_net.init_args.depth": {"type": "int", "low": 1, "high": 3},
                         "model.lr": {"type": "float", "low": 1e-3, "high": 1e-1, "log": True}},
        "sampler": {"name": "tpe", "seed": 0, "n_startup_trials": 2, "multivariate": True, "constant_liar": True},
        "pruner": {"name": "none"},
        "mlflow": {"experiment_name": "ui-sweep"},
    }))
    from ddt_lightning.sweep.command import main as sweep_main

    assert sweep_main(["--config", str(folder / "sweep.yaml")]) in (0, None)
    return uri


def start_server(folder: Path, uri: str) -> tuple[subprocess.Popen, str]:
    port = free_port()
    mlflow = Path(sys.executable).with_name("mlflow")
    server = subprocess.Popen(
        [str(mlflow), "server", "--backend-store-uri", uri, "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1"],
        cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"{base}/health", timeout=2) as response:
                if response.status == 200:
                    return server, base
        except OSError:
            time.sleep(0.5)
        assert server.poll() is None, "mlflow server exited"
    server.kill()
    raise AssertionError("mlflow server did not come up")


def run_name_cell(page, name: str):
    """The runs table's name cell for ``name`` (names also appear in breadcrumbs and menus)."""
    return page.locator('[id^="cell-attributes.`Run Name`"]').get_by_text(name, exact=True)


def test_compare_sweep_trials_and_find_the_tree_figure(tmp_path, monkeypatch):
    chromium = chromium_path()
    from playwright.sync_api import expect, sync_playwright

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    uri = fill_store(tmp_path)
    client = MlflowClient(uri)
    sweep = client.get_experiment_by_name("ui-sweep")
    cartpole = client.get_experiment_by_name("cartpole")
    # Fits and sweeps tag their experiments as model training.
    assert {cartpole.tags.get("mlflow.experimentKind"), sweep.tags.get("mlflow.experimentKind")} == {
        "custom_model_development"}
    runs = client.search_runs([sweep.experiment_id])
    parent = next(r for r in runs if "mlflow.parentRunId" not in r.data.tags)
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(children) == 3
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    server, base = start_server(tmp_path, uri)
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 1000})
            page.set_default_timeout(60_000)
            # The first page load builds the UI's caches; give every expectation the same minute.
            expect.set_options(timeout=60_000)

            # The fits' experiment opens on its runs table, listing both runs, with no toggle clicked.
            page.goto(experiment_ui_url(base, cartpole.experiment_id))
            for run in client.search_runs([cartpole.experiment_id]):
                expect(run_name_cell(page, run.info.run_name)).to_be_visible()
            expect(page.get_by_text(TRACE_ONBOARDING)).to_have_count(0)
            page.screenshot(path=SCREENSHOTS / "1-fits.png")

            # The sweep's experiment opens on its runs table too: the parent, and its children once expanded.
            page.goto(experiment_ui_url(base, sweep.experiment_id))
            expect(run_name_cell(page, parent.info.run_name)).to_be_visible()
            expect(page.get_by_text(TRACE_ONBOARDING)).to_have_count(0)
            parent_row = page.get_by_role("row").filter(has_text=parent.info.run_name)
            parent_row.get_by_role("button").first.click()
            for child in children:
                expect(run_name_cell(page, child.info.run_name)).to_be_visible()
            page.screenshot(path=SCREENSHOTS / "2-sweep-children.png")

            # Select two trials and compare them.
            for child in children[:2]:
                row = page.get_by_role("row").filter(has_text=child.info.run_name)
                row.get_by_role("checkbox").first.click(force=True)
            page.get_by_role("button", name="Compare").first.click()
            expect(page.get_by_text("Comparing 2 Runs")).to_be_visible()
            page.wait_for_timeout(1000)
            page.screenshot(path=SCREENSHOTS / "3-compare.png")
            # The params and metrics tables render as they scroll into view.
            metric = page.get_by_text("val/pref_acc", exact=True)
            for _ in range(20):
                if metric.count():
                    break
                page.mouse.move(600, 600)
                page.mouse.wheel(0, 600)
                page.wait_for_timeout(300)
            expect(metric.first).to_be_visible()
            swept = [key for key in children[0].data.params if key.startswith("sweep.")]
            assert swept, children[0].data.params
            for key in swept:
                expect(page.get_by_text(key, exact=True).first).to_be_attached()
            metric.first.scroll_into_view_if_needed()
            page.screenshot(path=SCREENSHOTS / "3-compare-metrics.png")

            # One trial's artifacts list the tree figure.
            child = children[0]
            page.goto(f"{base}/#/experiments/{sweep.experiment_id}/runs/{child.info.run_id}/artifacts")
            page.get_by_text("figures", exact=True).first.click()
            expect(page.get_by_text("tree.png", exact=True).first).to_be_visible()
            page.screenshot(path=SCREENSHOTS / "4-artifacts.png")
            browser.close()
    finally:
        os.killpg(server.pid, 15)
        server.wait(timeout=30)
