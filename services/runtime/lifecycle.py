"""Process lifecycle: one stop event set by SIGTERM/SIGINT, polled by every loop."""
from __future__ import annotations

import faulthandler
import logging
import signal
import sys
import threading

log = logging.getLogger(__name__)


def install_stop_event() -> threading.Event:
    """Return an event that SIGTERM and SIGINT set (the first signal; a second one is logged)."""
    stop = threading.Event()

    def handler(signum, _frame):
        if stop.is_set():
            log.warning("second signal %s: already stopping", signal.Signals(signum).name)
        else:
            log.info("received %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    install_stack_dumps()
    return stop


def install_stack_dumps() -> None:
    """A crash in native code (segfault, abort) prints every thread's Python stack to stderr, and
    SIGUSR1 prints them on demand, without stopping: how an operator (or a test) sees where a
    service that has stopped making progress is waiting."""
    faulthandler.enable(sys.stderr, all_threads=True)
    faulthandler.register(signal.SIGUSR1, sys.stderr, all_threads=True, chain=False)
