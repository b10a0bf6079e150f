"""The labelling page's answer latency, as a person meets it: ``ddt-lightning label`` on the paper's CartPole
config in a fresh process, headless Chromium (Playwright) answering 50 pairs by key, and the page's own
``performance.now()`` from each answer to the next pair shown (its animations decoded).

    python -m benchmarks.label_page

It also saves the page's screenshot as ``docs/label-cartpole.png``. The result is merged into
``benchmarks/results.json`` as the section ``label_page``.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.results_store import RESULTS_PATH, command_line, write_section

ROOT = Path(__file__).resolve().parent.parent
CONFIG = "configs/cartpole.yaml"
SCREENSHOT = ROOT / "docs" / "label-cartpole.png"
ANSWERS = 50
KEYS = ("ArrowLeft", "ArrowRight", "ArrowDown", "ArrowLeft", "Space")
BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
TARGET_P95_MS = 300.0


def free_port() -> int:
    """A port nothing listens on."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    """Serve, answer 50 pairs in the browser, and merge the latency section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    args = parser.parse_args(argv)
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    with tempfile.TemporaryDirectory(prefix="label-page-") as folder:
        server = subprocess.Popen(
            [sys.executable, "-m", "ddt_lightning", "label", "--config", str(ROOT / CONFIG), "--store",
             f"{folder}/labels.sqlite", "--pairs", str(ANSWERS + 10), "--port", str(free_port())],
            cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            url = next(line.split()[2] for line in server.stdout if line.startswith("labelling page: "))
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
                page = browser.new_page(viewport={"width": 1100, "height": 560})
                page.goto(url)
                page.fill("#labeller", "benchmark")
                page.press("#labeller", "Tab")
                page.wait_for_selector('body[data-pair="1"]')
                page.screenshot(path=SCREENSHOT)
                for answer in range(ANSWERS):
                    page.keyboard.press(KEYS[answer % len(KEYS)])
                    page.wait_for_selector(f'body[data-pair="{answer + 2}"]')
                timings = page.evaluate("window.ddtTimings")
                browser.close()
        finally:
            server.kill()
            server.wait()
    timings = sorted(float(t) for t in timings)
    p95 = timings[min(len(timings) - 1, int(0.95 * len(timings)))]
    section = {"config": CONFIG, "answers": len(timings), "p50_ms": statistics.median(timings), "p95_ms": p95,
               "max_ms": timings[-1], "screenshot": str(SCREENSHOT.relative_to(ROOT)),
               "targets": {"p95_lt_300_ms": p95 < TARGET_P95_MS}}
    path = write_section("label_page", section, command_line("benchmarks.label_page", argv), args.results)
    print(f"answer to next pair: median {section['p50_ms']:.0f} ms, p95 {p95:.0f} ms, max {timings[-1]:.0f} ms "
          f"over {len(timings)} answers; wrote section label_page of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
