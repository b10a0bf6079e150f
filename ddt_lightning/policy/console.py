"""What ``policy`` prints: one progress bar over the runs and one line per finished run, nothing else unless
``--verbose``."""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Iterator

from ddt_lightning import quiet

# Library warnings a policy call meets that the project cannot act on (none known today beyond the sweep's).
POLICY_WARNINGS: tuple[quiet.KnownWarning, ...] = ()


@contextlib.contextmanager
def policy_console(verbose: bool) -> Iterator[None]:
    """Within the block, the console of a policy call: as a sweep's (Lightning, Optuna and MLflow say only warnings
    unless ``verbose``), with the known warnings ignored and, unless ``verbose``, no artifact download bars."""
    from ddt_lightning.tracking import no_artifact_download_bars

    bars = contextlib.nullcontext() if verbose else no_artifact_download_bars()
    with bars, quiet.sweep_console(verbose), warnings.catch_warnings():
        quiet.ignore_warnings(POLICY_WARNINGS)
        yield


def run_line(variant: str, seed: int, true_return: float, learned_return: float, out_of_range: float,
             seconds: float) -> str:
    """One finished run in a line."""
    return (f"{variant} seed {seed}: true return {true_return:.1f}, learned return {learned_return:.1f}, "
            f"{100 * out_of_range:.1f}% of states out of range, {seconds:.0f}s")


class Progress:
    """One bar over the call's runs (or rounds: ``unit``) on a terminal only, and a line for each as it finishes."""

    def __init__(self, total: int, done: int, desc: str = "policy", unit: str = "run") -> None:
        from tqdm import tqdm

        # disable=None: no bar when stderr is not a terminal (a log file gets the run lines only).
        self.bar = tqdm(total=total, initial=done, unit=unit, desc=desc, disable=None, dynamic_ncols=True)

    def __call__(self, line: str) -> None:
        """Print ``line`` above the bar and count one run."""
        self.bar.write(line, file=sys.stdout)
        sys.stdout.flush()  # a log file or pipe gets each line as its run ends, not at the end of the call
        self.bar.update(1)

    def close(self) -> None:
        """Take the bar off the terminal."""
        self.bar.close()
