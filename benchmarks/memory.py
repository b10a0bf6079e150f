"""Memory benchmark: peak resident memory of the MNIST 10,000-pair dataset build and one training epoch.

Each measurement runs in a fresh process (``python -m benchmarks.memory --child CONFIG``) so the peak
(``ru_maxrss``) belongs to that build alone.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

MNIST_MODULE = "ddt_lightning.data.mnist"
NUM_PAIRS = 10_000


def peak_rss_mb() -> float:
    """Peak resident set size of this process since start or :func:`reset_peak_rss`, in MB.

    Linux's ``VmHWM``; ``ru_maxrss`` elsewhere, which on Linux would also carry the parent's peak across exec.
    """
    status = Path("/proc/self/status")
    if status.is_file():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def reset_peak_rss() -> bool:
    """Reset the peak to the current resident size (Linux ``clear_refs``); ``False`` where unsupported."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def skip_reason(config: str | Path) -> str | None:
    """Why the MNIST memory benchmark cannot run here, or ``None`` when it can."""
    if importlib.util.find_spec(MNIST_MODULE) is None:
        return f"{MNIST_MODULE} is not in this checkout (it comes with the MNIST data module branch)"
    if not Path(config).is_file():
        return f"{config} does not exist (it comes with the MNIST data module branch)"
    return None


def measure(config: str | Path) -> dict:
    """In this process: peak RSS after imports, after building 10,000 training pairs, after one epoch."""
    from benchmarks.training import build_from_config

    peak_reset = reset_peak_rss()  # measure from here: imports and interpreter start-up are not the build
    baseline = peak_rss_mb()
    with tempfile.TemporaryDirectory() as workdir:
        cli = build_from_config(config, workdir, [
            f"--data.init_args.num_train_pairs={NUM_PAIRS}", "--trainer.max_epochs=1", "--trainer.limit_val_batches=0",
            "--trainer.num_sanity_val_steps=0",
        ])
        cli.datamodule.setup("fit")
        after_build = peak_rss_mb()
        with contextlib.redirect_stdout(io.StringIO()):  # keep the progress bar off our JSON line
            cli.trainer.fit(cli.model, datamodule=cli.datamodule)
        after_epoch = peak_rss_mb()
    states = cli.datamodule.trajectories.states
    return {
        "config": str(config), "peak_reset_after_imports": peak_reset, "train_pairs": len(cli.datamodule.split_pairs("train")),
        "state_table_mb": states.numel() * states.element_size() / 2**20,
        "peak_rss_mb_after_imports": baseline, "peak_rss_mb_after_build": after_build,
        "peak_rss_mb_after_epoch": after_epoch, "build_peak_growth_mb": after_build - baseline,
        "epoch_peak_growth_mb": after_epoch - after_build,
    }


def run_memory(config: str | Path) -> dict:
    """The measurement in a fresh process, or ``{"skipped": reason}``."""
    reason = skip_reason(config)
    if reason is not None:
        return {"skipped": reason}
    output = subprocess.run(
        [sys.executable, "-m", "benchmarks.memory", "--child", str(config)], check=True, capture_output=True, text=True
    ).stdout
    return json.loads(output.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    """Entry point of the child process."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", required=True, help="config to measure in this process")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.child)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
