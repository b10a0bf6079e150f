"""A Trainer profiler that records nothing and costs nothing per hook call."""

from __future__ import annotations

import contextlib

from lightning.pytorch.profilers import PassThroughProfiler

# nullcontext is stateless, so one instance can be entered by every hook, nested or not.
_NO_OP_CONTEXT = contextlib.nullcontext()


class NullProfiler(PassThroughProfiler):
    """Lightning's default do-nothing profiler, handing every hook call one shared no-op context.

    Lightning wraps each of the ~64 hook calls of a training step in ``trainer.profiler.profile(name)``. The
    default ``PassThroughProfiler`` inherits a ``@contextmanager`` there, so each call builds and runs a
    generator: ~6% of a CartPole step (docs/performance.md). Set ``trainer.profiler`` to ``simple`` or
    ``advanced`` to profile a run instead.
    """

    def profile(self, action_name: str) -> contextlib.AbstractContextManager:
        """A no-op context manager (the same object every call)."""
        return _NO_OP_CONTEXT
