"""The driver's signals: SIGTERM and SIGINT end the run through its shutdown."""

from __future__ import annotations

import signal
from typing import Any


def sigterm_as_interrupt() -> None:
    """Make SIGTERM (`docker stop`, `ray job stop`, `kill`) and SIGINT (Ctrl-C) raise
    KeyboardInterrupt in the main thread, so `run_distributed` shuts everything down.

    SIGINT is set explicitly too: Python keeps SIGINT ignored when the process inherits it
    ignored (a background job `cmd &` of a non-interactive shell: scripts, CI and job runners),
    and the driver would then ignore Ctrl-C / `kill -INT` and go on training to the end.
    """

    def on_sigterm(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)
