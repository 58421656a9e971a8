"""Stop a run cleanly on SIGINT / SIGTERM: finish the generation, checkpoint, exit with the truth."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable


class StopOnSignal:
    """The first SIGINT or SIGTERM asks the run to stop at the next generation boundary; a second one raises
    ``KeyboardInterrupt`` at once (the last checkpoint then stays as it was).

    Use as a context manager around :func:`daim_torchrl.algorithms.run`, passing the object as ``stop``.
    Outside the main thread (where Python cannot install handlers) it never fires.

    Examples:
        >>> with StopOnSignal() as stop:
        ...     stop()
        False
    """

    def __init__(self, notify: Callable[[str], None] | None = None) -> None:
        self.signum: int | None = None
        self._notify = notify
        self._previous: dict[int, object] = {}

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        """128 + the signal number, as a shell reports a process ended by that signal."""
        return 128 + (self.signum or 0)

    def _handle(self, signum, _frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        if self._notify is not None:
            self._notify(
                f"{signal.Signals(signum).name}: stopping at the next generation boundary to write a checkpoint "
                "(send it again to quit at once, losing what followed the last checkpoint)"
            )

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


__all__ = ["StopOnSignal"]
