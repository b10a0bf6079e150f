"""The labelling page in headless Chromium (Playwright), as a person uses it: 12 pairs answered with keys and clicks
(one undo, one skip), the server SIGKILLed and restarted, the page going on at pair 13, and the export holding
exactly the 11 answers with their sides right. Screenshots of the CartPole and MNIST pages are saved under
``test-artifacts/label/`` (or ``$DDT_TEST_ARTIFACTS``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from conftest import REPO
from test_label import tiny_fit_config
from test_mlflow_ui import BROWSER_ARGS, chromium_path, free_port
from test_mnist import write_raw_mnist

from ddt_lightning.data.npz import load_preferences_npz
from ddt_lightning.label.store import ANSWERS, LabelStore

pytestmark = pytest.mark.slow
SCREENSHOTS = Path(os.environ.get("DDT_TEST_ARTIFACTS", REPO / "test-artifacts")) / "label"
# (pair shown, how it is answered: a key or a button, the answer) for 12 pairs: pair 5 skipped, and pair 8 answered,
# undone while pair 9 shows, and answered again.
UNDO = "undo"
STEPS = [(1, "key:ArrowLeft", "left"), (2, "key:ArrowRight", "right"), (3, "click:#equal", "equal"),
         (4, "key:=", "equal"), (5, "key: ", "skip"), (6, "click:#left", "left"), (7, "key:ArrowDown", "equal"),
         (8, "key:ArrowLeft", "left"), (9, "key:u", UNDO), (8, "key:ArrowRight", "right"),
         (9, "click:#right", "right"), (10, "key:ArrowLeft", "left"), (11, "key:ArrowRight", "right"),
         (12, "click:#left", "left")]

def start_server(folder: Path, arguments: list[str]) -> tuple[subprocess.Popen, str]:
    """``ddt-lightning label`` in a process of its own; returns it and the page's URL once it serves."""
    process = subprocess.Popen([sys.executable, "-m", "ddt_lightning", "label", *arguments], cwd=folder,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in process.stdout:
        if line.startswith("labelling page: "):
            return process, line.split()[2]
    raise AssertionError(f"the label server did not start (status {process.wait()})")


def act(page, how: str) -> None:
    kind, _, what = how.partition(":")
    if kind == "key":
        page.keyboard.press("Space" if what == " " else what)
    else:
        page.click(what)


def test_label_twelve_pairs_survive_a_sigkill_and_export_exactly_the_answers(tmp_path):
    chromium = chromium_path()
    from playwright.sync_api import expect, sync_playwright

    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    config = tiny_fit_config(tmp_path)
    store_path = tmp_path / "labels.sqlite"
    arguments = ["--config", str(config), "--store", str(store_path), "--pairs", "20", "--port", str(free_port())]
    server, url = start_server(tmp_path, arguments)
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
            page = browser.new_page(viewport={"width": 1100, "height": 900})
            page.set_default_timeout(30_000)
            expect.set_options(timeout=30_000)
            page.goto(url)
            page.fill("#labeller", "ann")
            page.press("#labeller", "Tab")  # the change event loads ann's first pair
            expect(page.locator("body")).to_have_attribute("data-pair", "1")
            page.screenshot(path=SCREENSHOTS / "cartpole.png")
            answered: dict[int, str] = {}
            for pair, how, answer in STEPS:
                expect(page.locator("body")).to_have_attribute("data-pair", str(pair))
                act(page, how)
                if answer == UNDO:
                    answered.pop(pair - 1)
                else:
                    answered[pair] = answer
                shown_next = pair - 1 if answer == UNDO else pair + 1
                expect(page.locator("body")).to_have_attribute("data-pair", str(shown_next))
            expect(page.locator("#progress")).to_contain_text("12 of 20 answered")

            server.send_signal(signal.SIGKILL)
            server.wait()
            server, url = start_server(tmp_path, arguments)
            page.goto(url)
            expect(page.locator("body")).to_have_attribute("data-pair", "13")
            expect(page.locator("body")).to_have_attribute("data-index", "13")
            browser.close()
    finally:
        server.kill()
        server.wait()

    store = LabelStore(store_path)
    kept = {pair: answer for pair, _, answer, _ in store.answers("ann")}
    assert kept == answered
    assert sum(answer != "skip" for answer in kept.values()) == 11
    export = tmp_path / "labels.npz"
    assert subprocess.run([sys.executable, "-m", "ddt_lightning", "label", "--store", str(store_path), "--export",
                           str(export)], cwd=tmp_path, check=True, capture_output=True).returncode == 0
    trajectories, pairs, _ = load_preferences_npz(export)
    labelled = [pair for pair in store.pairs() if kept.get(pair.id, "skip") != "skip"]
    assert len(pairs) == len(labelled) == 11
    pool = store.pool
    for i, stored in enumerate(labelled):
        assert pairs.labels[i].item() == ANSWERS[kept[stored.id]]
        for side in range(2):
            t, s, n = stored.sides[side]
            assert torch.equal(trajectories.states[trajectories.state_index[pairs.trajectory[i, side], :n]],
                               pool.states[pool.state_index[t, s:s + n]])


def test_the_mnist_page_shows_each_snippet_as_a_strip_of_digits(tmp_path):
    chromium = chromium_path()
    from playwright.sync_api import expect, sync_playwright

    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    write_raw_mnist(tmp_path, {"train": 200, "t10k": 60})
    config = tmp_path / "mnist.yaml"
    config.write_text(yaml.safe_dump({"data": {"class_path": "ddt_lightning.data.MNISTPreferenceDataModule",
                                               "init_args": {"root": str(tmp_path), "download": False,
                                                             "num_train_trajectories": 20, "num_val_trajectories": 10,
                                                             "num_test_trajectories": 10, "snippet_length": 6,
                                                             "num_train_pairs": 20, "num_val_pairs": 10,
                                                             "num_test_pairs": 10, "max_steps": 30}}}))
    server, url = start_server(tmp_path, ["--config", str(config), "--store", str(tmp_path / "mnist.sqlite"),
                                          "--pairs", "10", "--port", str(free_port())])
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
            page = browser.new_page(viewport={"width": 1100, "height": 600})
            page.goto(url)
            page.fill("#labeller", "ann")
            page.press("#labeller", "Tab")
            expect(page.locator("body")).to_have_attribute("data-pair", "1")
            strip = page.locator("#side0 img")
            expect(strip).to_be_visible()
            # Six 28-pixel digits with 2-pixel gaps, scaled 3x: (6 * 28 + 5 * 2) * 3 pixels wide.
            assert page.evaluate("document.querySelector('#side0 img').naturalWidth") == (6 * 28 + 5 * 2) * 3
            expect(page.locator("#side0 svg")).to_be_hidden()
            page.screenshot(path=SCREENSHOTS / "mnist.png")
            browser.close()
    finally:
        server.kill()
        server.wait()


def test_a_finished_online_page_shows_the_next_rounds_pair_without_a_reload(tmp_path):
    chromium = chromium_path()
    import threading

    from playwright.sync_api import expect, sync_playwright
    from werkzeug.serving import make_server

    from ddt_lightning.label.render import domain_of
    from ddt_lightning.label.server import FinishedPage, create_app
    from test_label import filled_store

    store = filled_store(tmp_path, pairs=2)
    domain = domain_of(json.loads(store.meta("data_config")), store.pool.state_shape)
    finished = FinishedPage("Every pair asked so far is answered.", poll_seconds=0.5)
    server = make_server("127.0.0.1", 0, create_app(store, domain, finished), threaded=True)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{server.server_port}/")
            page.fill("#labeller", "ann")
            page.press("#labeller", "Tab")
            for pair in (1, 2):
                expect(page.locator("body")).to_have_attribute("data-pair", str(pair))
                page.keyboard.press("ArrowLeft")
            expect(page.locator("body")).to_have_attribute("data-pair", "done")
            expect(page.locator("#finished")).to_have_text(finished.text)
            expect(page.locator("#commands")).to_be_hidden()
            # The online round adds its pairs to the served store; the waiting page picks the first one up.
            length = store.pairs()[0].sides[0][2]
            (added,) = store.add_pairs(store.pool, torch.tensor([[0, 1]]), torch.tensor([[0, 0]]),
                                       torch.tensor([[length, length]]))
            expect(page.locator("body")).to_have_attribute("data-pair", str(added), timeout=10_000)
            expect(page.locator("#progress")).to_contain_text("2 of 3 answered")
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
