"""Clean stop of the long-running live commands on Ctrl-C (SIGINT) or SIGTERM."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager


@contextmanager
def stop_on_signals():
    """An Event set by SIGINT or SIGTERM while the block runs (handlers restored after).

    The command's loop checks the event, finishes what it is doing (end-of-stream
    messages, the recording) and prints its summary line, instead of being cut
    short by an exception wherever it happened to be.
    """
    stop = threading.Event()
    previous = {}
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, frame: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
