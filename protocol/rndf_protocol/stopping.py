"""SIGTERM / SIGINT as a flag that a process's main loop polls.

A handler that sets a `threading.Event` can deadlock: Python runs the handler in the main
thread between bytecodes, and `Event.set` takes the lock that the main thread may be holding
inside `Event.wait` at that moment (seen: `rndf up` hung for good on SIGTERM, its main thread
stuck in `Condition.__enter__` under `Event.wait(0.2)`). This handler only assigns a flag.
"""

from __future__ import annotations

import signal
import time

POLL_S = 0.2


class StopSignal:
    """Installs the handlers (call from the main thread); `requested` turns true on the first
    SIGTERM or SIGINT."""

    def __init__(self) -> None:
        self.requested = False
        signal.signal(signal.SIGTERM, self._handle)
        signal.signal(signal.SIGINT, self._handle)

    def _handle(self, *_: object) -> None:
        self.requested = True

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until a stop is requested or `timeout` seconds pass -> whether one was."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.requested:
            left = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if left <= 0:
                break
            time.sleep(left)
        return self.requested
