"""Process lifecycle: one stop event set by SIGTERM/SIGINT, polled by every loop."""
from __future__ import annotations

import logging
import signal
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
    return stop
