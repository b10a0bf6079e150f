"""One results file, many benchmarks: each benchmark writes its own section of ``benchmarks/results.json``.

A section is what one benchmark measured, stamped with how: the command that made it, the code's git commit, the
machine and the date. Writing a section re-reads the file under a lock and replaces that section alone, so
benchmarks run at different times (or at once) never overwrite each other's numbers.
``python -m benchmarks.results_page`` renders the file as ``docs/results.md`` and the README's headline table.
"""

from __future__ import annotations

import datetime
import fcntl
import json
import shlex
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

RESULTS_PATH = Path(__file__).with_name("results.json")
ROOT = RESULTS_PATH.parent.parent
# What a measurement's numbers depend on; the files benchmarks write (results, pages, figures) are left out, so a
# benchmark that writes its section after another's still reads as measured on committed code.
CODE_PATHS = ("ddt_lightning", "benchmarks", "configs", "sweeps", "pyproject.toml",
              ":(exclude)benchmarks/results.json")


def command_line(module: str, argv: Sequence[str]) -> str:
    """The shell command that reruns ``python -m <module> <argv>`` from the repository root."""
    return " ".join(["python", "-m", module, *(shlex.quote(arg) for arg in argv)])


def code_version(root: Path = ROOT) -> dict[str, Any] | None:
    """The git commit of ``root`` and whether its code or configs differ from it, new files included (``None``
    outside a git checkout)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        # Porcelain status lists changed, staged and untracked (not ignored) files alike.
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all", "--", *CODE_PATHS],
                                cwd=root, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return {"commit": commit.stdout.strip(), "uncommitted_changes": bool(status.stdout.strip())}


def call_record(command: str) -> dict[str, Any]:
    """How a measurement was made: ``command``, the code's commit, this machine's details and today's date."""
    from benchmarks.timing import machine_info  # imports torch, which only a measurement needs

    return {"command": command, "code": code_version(), "machine": machine_info(),
            "date": datetime.date.today().isoformat()}


def stamp(section: dict[str, Any], command: str) -> dict[str, Any]:
    """``section`` with the command that made it, the code's commit, this machine's details, today's date and
    ``status: measured``."""
    record = call_record(command)
    # A section's own "command" would silently replace the benchmark's call on the results page.
    clashing = sorted(record.keys() & section.keys())
    if clashing:
        raise ValueError(f"section must hold none of the stamp's keys (command, code, machine, date) but got "
                         f"{clashing}.")
    return {**record, "status": "measured", **section}


def merge_section(path: str | Path, name: str, section: dict[str, Any]) -> dict[str, Any]:
    """Replace section ``name`` of the JSON file at ``path`` with ``section``, keeping every other section.

    The file is created when missing. The read, update and write happen under an exclusive ``flock`` on the
    file itself and in place (not through a renamed temporary file, whose new inode a waiting writer would not
    see), so two benchmarks finishing together both keep their sections. Returns the whole merged content.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+", encoding="utf-8") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        handle.seek(0)
        text = handle.read()
        results = json.loads(text) if text.strip() else {}
        if not isinstance(results, dict):
            raise ValueError(f"{path} must hold a JSON object of sections but holds {type(results).__name__}.")
        results[name] = section
        handle.seek(0)
        handle.truncate()
        handle.write(json.dumps(results, indent=1) + "\n")
    return results


def write_section(name: str, section: dict[str, Any], command: str, path: str | Path = RESULTS_PATH) -> Path:
    """Stamp ``section`` (command, code, machine, date) and merge it into the results file as ``name``."""
    merge_section(path, name, stamp(section, command))
    return Path(path)
