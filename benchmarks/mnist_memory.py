"""Resident memory that building an MNIST preference dataset adds beyond the decoded image tensor.

    python -m benchmarks.mnist_memory [--config configs/mnist_digits.yaml] [--root ../shared/data]

Takes the data settings of the config, asks for 10,000 training pairs of 20-step snippets, and builds the
data once per trajectory mode (gridworld on an 11x11 grid so every episode has >= 20 steps; sequences of
20-50 images), each in a fresh process.  Prints the resident set size (VmRSS) before and after the build, the
size of the image tensor, and what the build added beyond it; also the peak (VmHWM) growth. The results are
merged into ``benchmarks/results.json`` as the section ``mnist_memory``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import yaml

from benchmarks.results_store import RESULTS_PATH, command_line, write_section

TARGET_MB = 100.0
MODES = {
    "gridworld": {"mode": "gridworld", "grid_size": 11, "max_steps": 100},
    "sequences": {"mode": "sequences", "min_length": 20, "max_length": 50},
}


def memory_mb(field: str) -> float:
    """A ``/proc/self/status`` memory field (``VmRSS``, ``VmHWM``) in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"{field} not in /proc/self/status")


def measure(settings: dict) -> dict:
    """Build the data module with ``settings`` in this process and return the memory figures (MB)."""
    import torch

    from ddt_lightning.data import MNISTPreferenceDataModule
    from ddt_lightning.envs.mnist_images import load_mnist

    # Read MNIST once first so imports, file cache and torchvision's one-off allocations are in the baseline.
    for train in (True, False):
        load_mnist(settings["root"], train=train, download=settings["download"])
    rss_before, peak_before = memory_mb("VmRSS"), memory_mb("VmHWM")
    data = MNISTPreferenceDataModule(**settings)
    data.setup("fit")
    rss_after, peak_after = memory_mb("VmRSS"), memory_mb("VmHWM")
    images_mb = data.trajectories.states.nbytes / 2**20
    return {
        "train_pairs": len(data.split_pairs("train")), "snippet_length": int(data.split_pairs("train").length.max()),
        "trajectories": data.trajectories.num_trajectories, "shortest": int(data.trajectories.lengths.min()),
        "image_tensor_mb": images_mb, "rss_added_mb": rss_after - rss_before,
        "rss_added_beyond_images_mb": rss_after - rss_before - images_mb,
        "peak_growth_mb": peak_after - peak_before, "torch_threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> int:
    """Measure each trajectory mode in a fresh process, print and record; exit 1 when a target is missed."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/mnist_digits.yaml")
    parser.add_argument("--root", default=None, help="MNIST root (default: the config's)")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        print(json.dumps(measure(json.loads(args.child))))
        return 0
    settings = yaml.safe_load(Path(args.config).read_text())["data"]["init_args"]
    if args.root is not None:
        settings["root"] = args.root
    settings.update(num_train_pairs=10_000, snippet_length=20)
    failed = False
    modes = {}
    for name, overrides in MODES.items():
        child = json.dumps({**settings, **overrides})
        output = subprocess.run([sys.executable, "-m", "benchmarks.mnist_memory", "--child", child], check=True,
                                capture_output=True, text=True).stdout
        result = modes[name] = json.loads(output.strip().splitlines()[-1])
        ok = result["rss_added_beyond_images_mb"] < TARGET_MB
        failed |= not ok
        print(f"{name}: {result['train_pairs']} train pairs of {result['snippet_length']}-step snippets, "
              f"{result['trajectories']} trajectories (shortest {result['shortest']}); image tensor "
              f"{result['image_tensor_mb']:.1f} MB; RSS added {result['rss_added_mb']:.1f} MB, beyond the image "
              f"tensor {result['rss_added_beyond_images_mb']:.1f} MB (target < {TARGET_MB:.0f}: "
              f"{'met' if ok else 'MISSED'}); peak RSS growth {result['peak_growth_mb']:.1f} MB")
    write_section("mnist_memory", {"config": args.config, "modes": modes},
                  command_line("benchmarks.mnist_memory", argv), args.results)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
