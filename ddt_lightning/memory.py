"""How much memory this process may still take, and a one-line check that a model fits in it.

On the CPU the memory available is the smaller of the kernel's ``MemAvailable`` (``/proc/meminfo``) and the
limit of the process's cgroup (``memory.max`` under cgroup v2, ``memory.limit_in_bytes`` under v1), because a
container can be limited well below what the machine has free; where neither can be read (not Linux) nothing is
checked. On a CUDA device it is the device's free memory.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ddt_lightning.checks import ConfigError

MEMINFO = Path("/proc/meminfo")
CGROUP_LIMITS = (Path("/sys/fs/cgroup/memory.max"), Path("/sys/fs/cgroup/memory/memory.limit_in_bytes"))


def _mem_available(meminfo: Path) -> int | None:
    try:
        lines = meminfo.read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024  # the kernel writes kB
    return None


def _cgroup_limit(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    # cgroup v2 writes "max" for no limit; v1 writes a number near 2^63 instead, which min() then ignores.
    return None if text == "max" or not text.isdigit() else int(text)


def available_memory_bytes(meminfo: Path = MEMINFO, cgroup_limits: tuple[Path, ...] = CGROUP_LIMITS) -> int | None:
    """The smaller of ``MemAvailable`` and the cgroup memory limit, in bytes; ``None`` when neither is readable."""
    values = [_mem_available(meminfo), *(_cgroup_limit(path) for path in cgroup_limits)]
    known = [value for value in values if value is not None]
    return min(known) if known else None


def format_bytes(count: int) -> str:
    """``count`` bytes in the largest binary unit that keeps it at least 1 (``'5.4 GiB'``)."""
    for unit, shift in (("TiB", 40), ("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if count >= 1 << shift:
            # Integer division first: a deep tree's byte count can be too large for a float.
            return f"{count >> shift:,} {unit}" if count >> shift >= 1000 else f"{count / (1 << shift):.1f} {unit}"
    return f"{count} B"


def device_memory_bytes(device: torch.device) -> int | None:
    """Free bytes on ``device``: :func:`available_memory_bytes` for the CPU, the free memory of a CUDA device."""
    if device.type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    return available_memory_bytes() if device.type == "cpu" else None


def require_memory(
    needed: dict[str, int], arg: str, what: str, value: str, device: torch.device = torch.device("cpu")
) -> None:
    """Fail in one line unless the sum of ``needed`` (bytes by purpose) is free on ``device``.

    Raises:
        ConfigError: ``"<arg> must be small enough to fit in memory (<what> needs <total> = <part> for <purpose>
            + ...; <free> available) but got <value>."``; one purpose reads ``needs <total> for <purpose>``.
    """
    available = device_memory_bytes(device)
    total = sum(needed.values())
    if available is None or total <= available:
        return
    parts = " + ".join(f"{format_bytes(count)} for {purpose}" for purpose, count in needed.items())
    breakdown = f"{format_bytes(total)} = {parts}" if len(needed) > 1 else parts
    where = "" if device.type == "cpu" else f" on {device}"
    raise ConfigError(f"{arg} must be small enough to fit in memory ({what} needs {breakdown}; "
                      f"{format_bytes(available)} available{where}) but got {value}.")
