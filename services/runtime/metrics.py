"""Prometheus metrics per service, named ``firebim_<stage>_<what>_<unit>``."""
from __future__ import annotations

import logging
import resource

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

log = logging.getLogger(__name__)

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 900)


def peak_rss_bytes() -> float:
    """Peak resident set size of this process (getrusage's ru_maxrss: KiB on Linux)."""
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def prefix(service: str) -> str:
    return "firebim_" + service.replace("-", "_")


class ServiceMetrics:
    """The metrics every service exports, in its own registry."""

    def __init__(self, service: str):
        self.service = service
        self.registry = CollectorRegistry()
        p = prefix(service)
        r = self.registry
        self.up = Gauge(f"{p}_up", "1 while the service runs", registry=r)
        self.rejected = Counter(f"{p}_rejected_messages_total",
                                "Messages rejected (malformed, too large, unknown)", ["reason"], registry=r)
        self.tasks = Counter(f"{p}_tasks_total", "Tasks finished by outcome", ["outcome"], registry=r)
        self.task_seconds = Histogram(f"{p}_task_duration_seconds", "Time to run one task",
                                      buckets=LATENCY_BUCKETS, registry=r)
        self.payload_bytes = Counter(f"{p}_payload_bytes_total", "Payload bytes received", registry=r)
        self.progress = Gauge(f"{p}_progress_ratio", "Progress of the long step in hand, 0-1", registry=r)
        self.peak_rss = Gauge(f"{p}_peak_rss_bytes", "Peak resident memory of the process (Linux VmHWM)",
                              registry=r)
        self.peak_rss.set_function(peak_rss_bytes)
        self.up.set(1)

    def serve(self, port: int) -> int:
        """Start the /metrics endpoint on `port` (0 = disabled). Returns the port."""
        if port:
            start_http_server(port, addr="0.0.0.0", registry=self.registry)
            log.info("metrics on :%d/metrics", port)
        return port
