"""metrics.py: Prometheus metrics read from the backend at scrape time.

Workers run in other processes (or machines), so nothing is counted in the API
process: each scrape asks the backend for jobs per state, queue depth and the
stage-duration histogram the workers keep up to date.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily

from service.queue.base import STAGE_BUCKETS, Backend


class BackendCollector:
    """A prometheus_client collector over one backend."""

    def __init__(self, backend: Backend) -> None:
        self.backend = backend

    def collect(self):
        """Yield the metric families (called on each scrape)."""
        counts = self.backend.counts()
        jobs = GaugeMetricFamily("crossgen_jobs", "Jobs by state", labels=["state"])
        for state, n in counts.items():
            jobs.add_metric([state], n)
        yield jobs
        yield GaugeMetricFamily(
            "crossgen_queue_depth", "Jobs waiting for a worker", value=counts.get("queued", 0)
        )
        hist = HistogramMetricFamily(
            "crossgen_stage_duration_seconds", "Pipeline stage durations", labels=["stage"]
        )
        bounds = [f"{b:g}" for b in STAGE_BUCKETS] + ["+Inf"]
        for stage, h in self.backend.stage_histogram().items():
            hist.add_metric([stage], list(zip(bounds, h["buckets"], strict=True)), h["sum"])
        yield hist


def build_registry(backend: Backend) -> CollectorRegistry:
    """A registry of its own per app, holding the backend collector."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(BackendCollector(backend))
    return registry
