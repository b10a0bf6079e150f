"""Timing helpers shared by the benchmarks: medians over repeats, and the machine's details."""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable

import torch


def median_seconds(run: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time in seconds of ``run()`` over ``repeats`` calls, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo``), where the system says."""
    try:
        with open("/proc/cpuinfo") as handle:
            return next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), None)
    except OSError:
        return None


def machine_info() -> dict[str, object]:
    """The details a timing (or a fit's last bits) depends on: CPU count and model, torch's vector kernels,
    threads, torch version, platform, GPU."""
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "torch_version": torch.__version__,
        "python_version": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        # Which vector kernels torch picked: fits differ in the last bits between AVX2 and AVX-512 hosts, and the
        # training that follows them can differ in its results.
        "cpu_model": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "load_average_at_start": load,
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
