"""The docs' MLflow UI screenshots, taken from a real sweep: ``sweeps/cartpole.yaml`` as shipped (20 trials).

Run from the repository root::

    python -m benchmarks.ui_screenshots --out docs/                          # run the sweep, then shoot
    python -m benchmarks.ui_screenshots --out docs/ --store /tmp/ui-shots/mlruns/mlflow.db   # reuse a sweep's store

The sweep runs in a fresh working folder (``--work``), ``mlflow ui`` serves its store on 127.0.0.1, and headless
Chromium (Debian's ``chromium``, driven by Playwright) saves two pictures under ``--out``:

- ``mlflow-ui-sweep.png``: the sweep experiment's runs table with the parent run expanded to its trials, and the
  columns val/pref_acc, each trial's Optuna state and the swept depth and beta;
- ``mlflow-ui-compare.png``: the compare view of the trials, a parallel-coordinates plot of val/pref_acc against
  depth and beta.

MLflow's assistant side panel, which opens by itself on a browser's first visit, is closed first. The clicks
follow MLflow 3.18's UI (the version in constraints.txt); another version may need other selectors.
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mlflow import MlflowClient
from mlflow.entities import Experiment, Run

from ddt_lightning.checks import ConfigError, require
from ddt_lightning.sweep.config import load_sweep_config
from ddt_lightning.tracking import experiment_ui_url

REPO = Path(__file__).resolve().parents[1]
SWEEP_FILE = REPO / "sweeps" / "cartpole.yaml"
BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# The runs table's extra columns, and the parallel-coordinates axes of the compare view (the metric last).
TABLE_COLUMNS = ["val/pref_acc", "sweep.model.reward_net.init_args.depth", "sweep.model.reward_net.init_args.beta",
                 "optuna.trial_state"]
# Plotly clips the first axis's title when it is long; the model's own params hold the same values as the
# sweep.* ones and have shorter names.
PLOT_PARAMS = ["reward_net/init_args/depth", "reward_net/init_args/beta"]
PLOT_METRIC = "val/pref_acc"
HIDDEN_COLUMNS = ["Dataset", "Source", "Models"]  # empty for these runs; they would push the sweep's columns off
TRACE_ONBOARDING = "Send your first trace"  # the GenAI mode's first screen
UI_TIMEOUT_MS = 120_000  # the first page load builds the UI's caches, slow on a busy machine


def run_sweep(sweep_file: Path, work: Path, uri: str, workers: int) -> float:
    """Run ``ddt-lightning sweep`` on ``sweep_file`` in ``work`` with its store at ``uri``; the wall seconds."""
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    command = [sys.executable, "-m", "ddt_lightning", "sweep", "--config", str(sweep_file), "--workers", str(workers)]
    log = work / "sweep.log"
    print(f"sweep: {' '.join(command[3:])} in {work} (log {log})", flush=True)
    started = time.perf_counter()
    with open(log, "w") as handle:
        subprocess.run(command, cwd=work, env=env, stdout=handle, stderr=subprocess.STDOUT, check=True)
    return time.perf_counter() - started


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextmanager
def mlflow_ui(uri: str, work: Path, timeout_s: float = 300.0) -> Iterator[str]:
    """Serve the store at ``uri`` with ``mlflow ui`` on a free local port; yields its base URL, stops it on exit."""
    port = free_port()
    with open(work / "mlflow-ui.log", "w") as log:
        server = subprocess.Popen(
            [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri, "--host", "127.0.0.1",
             "--port", str(port)],
            cwd=work, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                with urllib.request.urlopen(f"{base}/health", timeout=2) as response:
                    if response.status == 200:
                        break
            except OSError:
                pass
            if server.poll() is not None:
                raise RuntimeError(f"mlflow ui exited with code {server.returncode}; see {work / 'mlflow-ui.log'}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"mlflow ui did not answer {base}/health within {timeout_s:.0f} s")
            time.sleep(0.5)
        yield base
    finally:
        # The server's workers share its process group; stop them all.
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait()


def sweep_runs(client: MlflowClient, experiment: Experiment) -> tuple[Run, list[Run]]:
    """The experiment's newest sweep parent run and its trial runs, in trial order."""
    experiment_id = experiment.experiment_id
    parents = client.search_runs([experiment_id], "tags.`ddt_sweep.role` = 'parent'",
                                 order_by=["attributes.start_time DESC"], max_results=1)
    require(bool(parents), f"experiment {experiment.name!r}", "an experiment holding a sweep's parent run",
            "no parent run")
    parent = parents[0]
    trials = client.search_runs(
        [experiment_id], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'", max_results=1000)
    trials.sort(key=lambda run: int(run.data.tags.get("optuna.trial_number", "0")))
    return parent, trials


def close_assistant(page, appear_ms: int = 15_000) -> None:
    """Close MLflow's assistant panel, which opens by itself on a browser's first visit, and check it is gone."""
    from playwright.sync_api import TimeoutError, expect

    close = page.locator('[data-component-id="mlflow.assistant.chat_panel.close"]')
    try:
        close.first.wait_for(state="visible", timeout=appear_ms)
    except TimeoutError:  # the panel is closed already
        return
    close.first.click()
    expect(close).to_have_count(0)


def show_columns(page, hide: list[str], show: list[str]) -> None:
    """Untick ``hide`` and tick ``show`` in the runs table's Columns menu."""
    page.get_by_role("button", name="Columns").click()
    panel = page.get_by_test_id("column-selector-panel")
    search = panel.get_by_placeholder("Search columns")
    for name in [*hide, *show]:
        search.fill(name)
        node = panel.locator(".du-bois-light-tree-treenode").filter(has=page.get_by_text(name, exact=True))
        node.locator(".du-bois-light-tree-checkbox").first.click()
    page.keyboard.press("Escape")


def fit_columns(page, names: list[str]) -> None:
    """Widen the named columns to their content, as a double click on a header's edge does."""
    for header in page.locator(".ag-header-cell").all():
        column = header.get_attribute("col-id") or ""
        if any(f"`{name}`" in column for name in names):
            header.locator(".ag-header-cell-resize").dblclick()


def run_name_cell(page, name: str):
    """The runs table's name cell for ``name`` (names also appear in breadcrumbs and menus)."""
    return page.locator('[id^="cell-attributes.`Run Name`"]').get_by_text(name, exact=True)


def rest_the_mouse(page, size: dict[str, int]) -> None:
    """Blur the focused control and move the pointer to an empty spot, so no highlight shows in the picture."""
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.mouse.move(size["width"] * 0.6, size["height"] - 4)
    page.wait_for_timeout(500)


def shoot(page, path: Path, max_kb: int) -> None:
    """Save the page as an optimised PNG, reduced to 256 colours if it is over ``max_kb``."""
    from PIL import Image

    image = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
    image.save(path, optimize=True)
    if path.stat().st_size > max_kb * 1024:
        # UI pictures are mostly flat colour, so a palette keeps them sharp.
        image.quantize(colors=256).save(path, optimize=True)
    print(f"  {path}: {image.width}x{image.height}, {path.stat().st_size / 1024:.0f} KB", flush=True)


def take_screenshots(base: str, experiment_id: str, parent: Run, trials: list[Run], out: Path,
                     size: dict[str, int], max_kb: int) -> None:
    """Save the runs table (parent expanded) and the trials' compare view under ``out``."""
    from playwright.sync_api import expect, sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    require(chromium is not None, "chromium", "installed (apt-get install chromium)", None)
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
        try:
            page = browser.new_page(viewport=size)
            page.set_default_timeout(UI_TIMEOUT_MS)
            expect.set_options(timeout=UI_TIMEOUT_MS)

            # The runs table, in model-training mode, the parent expanded to its trials.
            page.goto(experiment_ui_url(base, experiment_id))
            expect(run_name_cell(page, parent.info.run_name)).to_be_visible()
            close_assistant(page)
            show_columns(page, HIDDEN_COLUMNS, TABLE_COLUMNS)
            page.get_by_role("row").filter(has=run_name_cell(page, parent.info.run_name)).get_by_role(
                "button").first.click()
            for trial in trials:
                expect(run_name_cell(page, trial.info.run_name)).to_be_visible()
            fit_columns(page, ["Run Name", *TABLE_COLUMNS])
            expect(page.get_by_text(TRACE_ONBOARDING)).to_have_count(0)
            rest_the_mouse(page, size)
            shoot(page, out / "mlflow-ui-sweep.png", max_kb)

            # Tick every trial and compare them.
            for trial in trials:
                page.get_by_role("row").filter(has=run_name_cell(page, trial.info.run_name)).get_by_role(
                    "checkbox").first.click(force=True)
            page.get_by_role("button", name="Compare").first.click()
            heading = page.get_by_text(f"Comparing {len(trials)} Runs")
            expect(heading).to_be_visible()
            # The Compare button's link drops the UI mode, and the side menu would switch to GenAI; keep model training.
            page.goto(f"{page.url}&workflowType=machine_learning")
            expect(heading).to_be_visible()
            page.get_by_role("button", name="Clear All").click()
            selects = page.locator(".du-bois-light-select")  # Parameters, then Metrics
            for index, names in ((0, PLOT_PARAMS), (1, [PLOT_METRIC])):
                for name in names:
                    selects.nth(index).click()
                    page.keyboard.type(name)
                    page.locator(f'.du-bois-light-select-item-option[title="{name}"]').click()
                page.keyboard.press("Escape")
            for name in [*PLOT_PARAMS, PLOT_METRIC]:
                expect(page.locator(".js-plotly-plot").get_by_text(name, exact=True)).to_be_visible()
            close_assistant(page, appear_ms=1_000)
            rest_the_mouse(page, size)
            page.wait_for_timeout(1000)  # the plot's lines draw after its axes
            shoot(page, out / "mlflow-ui-compare.png", max_kb)
        finally:
            browser.close()


def main(argv: list[str] | None = None) -> int:
    """Run the sweep (unless ``--store`` is given), serve its store and save the two screenshots."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="docs", help="folder for the PNGs")
    parser.add_argument("--work", default="/tmp/ui-shots", help="working folder for the sweep (new or empty)")
    parser.add_argument("--store", default=None,
                        help="an existing sweep's mlflow.db (or sqlite:/// URI) to shoot instead of running the sweep")
    parser.add_argument("--sweep", default=str(SWEEP_FILE), help="the sweep file")
    parser.add_argument("--workers", type=int, default=1, help="sweep worker processes")
    parser.add_argument("--width", type=int, default=1600, help="browser viewport width")
    parser.add_argument("--height", type=int, default=1000, help="browser viewport height")
    parser.add_argument("--max-kb", type=int, default=400, help="PNGs larger than this are reduced to 256 colours")
    args = parser.parse_args(argv)
    try:
        sweep = load_sweep_config(args.sweep)
        work, out = Path(args.work).resolve(), Path(args.out).resolve()
        out.mkdir(parents=True, exist_ok=True)
        if args.store is None:
            require(not work.exists() or not any(work.iterdir()), "--work",
                    "a new or empty folder (or give --store to reuse a sweep's store)", str(work))
            work.mkdir(parents=True, exist_ok=True)
            uri = f"sqlite:///{work}/mlruns/mlflow.db"
            seconds = run_sweep(sweep.path, work, uri, args.workers)
            print(f"sweep: {sweep.n_trials} trials in {seconds:.0f} s", flush=True)
        else:
            uri = args.store if args.store.startswith("sqlite:") else f"sqlite:///{Path(args.store).resolve()}"
            work.mkdir(parents=True, exist_ok=True)
        client = MlflowClient(uri)
        experiment = client.get_experiment_by_name(sweep.experiment_name)
        require(experiment is not None, "the store", f"a store holding the experiment {sweep.experiment_name!r}",
                uri)
        parent, trials = sweep_runs(client, experiment)
        print(f"{sweep.experiment_name}: parent run {parent.info.run_name}, {len(trials)} trials", flush=True)
        with mlflow_ui(uri, work) as base:
            take_screenshots(base, experiment.experiment_id, parent, trials, out,
                             {"width": args.width, "height": args.height}, args.max_kb)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
