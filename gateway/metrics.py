"""``GET /metrics``: the gateway's counters and gauges in the Prometheus text format.

A custom collector reads the gateway's own views (``stats``, ``health``, ``attitude``,
``drift``) when Prometheus scrapes, so nothing is counted twice and nothing runs on the reader
thread. Every series carries a ``device`` label; names follow the Prometheus conventions
(``_total`` for counters, base units ``_seconds`` and ``_bytes``; angles stay in degrees, as
everywhere in the API). docs/gateway.md lists them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

__all__ = ["GatewayCollector", "router", "registry_for"]

AXES = ("roll", "pitch", "azimuth")
DRIFT_AXES = ("x", "y", "z")
# decoder counter -> (metric name, help); frames_ok is the headline "frames" counter.
_DECODER = {
    "frames_ok": ("stabplat_frames_total", "frames decoded with a good CRC"),
    "bytes_received": ("stabplat_decoder_received_bytes_total", "bytes fed to the decoder"),
    "crc_errors": ("stabplat_decoder_crc_errors_total", "candidate frames whose CRC failed"),
    "bytes_skipped": ("stabplat_decoder_skipped_bytes_total", "bytes outside any good frame"),
    "frames_lost": ("stabplat_frames_lost_total", "frames missing from the sequence numbers"),
}
_PIPELINE = {
    "reads": "reads from the link",
    "samples": "IMU samples calibrated",
    "batches": "batches handed to the listeners",
    "estimates": "estimator updates",
    "estimator_errors": "estimator updates that raised",
    "estimator_resets": "estimator restarts",
    "board_resets": "board reboots seen",
}
_GAUGE_COUNTERS = {"queued"}  # a publisher's queue depth is a level, not a count


class GatewayCollector(Collector):
    """Reads ``get_gateway()`` at scrape time; nothing is exported while it returns None."""

    def __init__(self, get_gateway: Callable[[], Any], extra: Callable[[], Any] | None = None):
        self._get_gateway = get_gateway
        self._extra = extra  # more {publisher: {counter: value}} (live page, Foxglove, MCAP)

    def collect(self) -> Iterator[Metric]:
        gw = self._get_gateway()
        if gw is None:
            return
        dev = [gw.device]
        stats, health = gw.stats(), gw.health()

        def gauge(name: str, doc: str, value: float | None, unit: str = "") -> GaugeMetricFamily:
            g = GaugeMetricFamily(name, doc, labels=["device"], unit=unit)
            if value is not None:
                g.add_metric(dev, float(value))
            return g

        def counter(name: str, doc: str, value: float) -> CounterMetricFamily:
            c = CounterMetricFamily(name.removesuffix("_total"), doc, labels=["device"])
            c.add_metric(dev, float(value))
            return c

        yield gauge("stabplat_up", "1 while the gateway is healthy (GET /health 200)", health.ok)
        yield gauge("stabplat_uptime_seconds", "seconds since the gateway started", stats.uptime_s)
        # link
        link = stats.link
        yield gauge("stabplat_link_up", "1 while the link to the board is up", link["up"])
        yield counter("stabplat_link_connects_total", "link (re)connections", link["connects"])
        yield counter("stabplat_link_disconnects_total", "link losses", link["disconnects"])
        yield counter("stabplat_link_received_bytes_total", "bytes read", link["bytes_in"])
        yield counter("stabplat_link_sent_bytes_total", "bytes written", link["bytes_out"])
        # decoder
        for key, (name, doc) in _DECODER.items():
            if key in stats.decoder:
                yield counter(name, doc, stats.decoder[key])
        rejected = CounterMetricFamily(
            "stabplat_decoder_rejected_frames",
            "frames with a good CRC that could not be decoded, by reason",
            labels=["device", "reason"],
        )
        for key in ("oversize", "unknown_type", "bad_payload", "bad_version"):
            if key in stats.decoder:
                rejected.add_metric([gw.device, key], stats.decoder[key])
        yield rejected
        # pipeline
        for key, doc in _PIPELINE.items():
            if key in stats.pipeline:
                yield counter(f"stabplat_pipeline_{key}_total", doc, stats.pipeline[key])
        if "last_process_ms" in stats.pipeline:
            yield gauge(
                "stabplat_pipeline_process_seconds",
                "time the reader spent on its last read (decode, calibrate, estimate)",
                stats.pipeline["last_process_ms"] / 1000.0,
            )
        # publishers and listeners
        publishers = dict(stats.publishers)
        if self._extra is not None:
            publishers.update(self._extra() or {})
        live = dict(publishers.pop("live", {}))
        yield gauge("stabplat_live_clients", "clients streaming GET /live", live.pop("clients", 0))
        if live:
            publishers["live"] = live
        items = CounterMetricFamily(
            "stabplat_publisher_items",
            "items of each publisher or listener, by what happened to them",
            labels=["device", "publisher", "outcome"],
        )
        queued = GaugeMetricFamily(
            "stabplat_publisher_queued", "items waiting in a queue", labels=["device", "publisher"]
        )
        for pub, counters in sorted(publishers.items()):
            for key, value in sorted(counters.items()):
                if not isinstance(value, int | float) or isinstance(value, bool):
                    continue
                if key in _GAUGE_COUNTERS:
                    queued.add_metric([gw.device, pub], value)
                else:
                    items.add_metric([gw.device, pub, key], value)
        yield items
        yield queued
        # commands
        commands = CounterMetricFamily(
            "stabplat_commands",
            "commands to the board, by outcome (submitted, sent, acked, nacked, retries, ...)",
            labels=["device", "outcome"],
        )
        for key, value in sorted(stats.commands.items()):
            commands.add_metric([gw.device, key], value)
        yield commands
        # health
        yield gauge(
            "stabplat_last_frame_age_seconds",
            "seconds since the last frame arrived",
            health.last_frame_age_s,
        )
        yield gauge("stabplat_frame_rate_hertz", "frames per second", health.frame_rate_hz)
        state = GaugeMetricFamily(
            "stabplat_estimator_state",
            "1 for the estimator's current state",
            labels=["device", "state"],
        )
        state.add_metric([gw.device, health.estimator_state], 1.0)
        yield state
        mode = GaugeMetricFamily(
            "stabplat_board_mode", "1 for the board's current mode", labels=["device", "mode"]
        )
        mode.add_metric([gw.device, health.board_mode], 1.0)
        yield mode
        # attitude, rates, drift
        attitude, drift = gw.attitude(), gw.drift()
        yield from _per_axis(
            gw.device,
            ("stabplat_attitude_degrees", "estimated attitude (Euler angles)"),
            attitude.euler_deg if attitude else None,
        )
        yield from _per_axis(
            gw.device,
            ("stabplat_attitude_sigma_degrees", "1-sigma of the estimated attitude"),
            attitude.sigma_deg if attitude else None,
        )
        yield from _per_axis(
            gw.device,
            ("stabplat_attitude_rate_degrees_per_second", "platform angular rate"),
            attitude.rate_dps if attitude else None,
        )
        yield from _per_axis(
            gw.device,
            ("stabplat_gyro_drift_degrees_per_hour", "estimated gyro drift"),
            drift.drift_dph if drift else None,
            DRIFT_AXES,
        )


def _per_axis(
    device: str,
    name_doc: tuple[str, str],
    values: Any,
    axes: tuple[str, ...] = AXES,
) -> Iterator[Metric]:
    g = GaugeMetricFamily(name_doc[0], name_doc[1], labels=["device", "axis"])
    if values is not None:
        for axis, value in zip(axes, values, strict=True):
            g.add_metric([device, axis], float(value))
    yield g


def registry_for(
    get_gateway: Callable[[], Any], extra: Callable[[], Any] | None = None
) -> CollectorRegistry:
    """A registry of its own (not the process-global one) holding the gateway's collector."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(GatewayCollector(get_gateway, extra))
    return registry


router = APIRouter(tags=["metrics"])


def _extra(app: Any) -> dict[str, dict[str, int]]:
    """Counters of the consumers attached outside the gateway (live page, Foxglove, MCAP)."""
    out: dict[str, dict[str, int]] = {}
    live = getattr(app.state, "live", None)
    if live is not None:
        out["live"] = {"clients": live.clients, "connects": live.connects, "events": live.events}
    for sink in getattr(app.state, "sinks", ()):
        out[sink.name] = sink.counters()
    return out


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text"}},
)
def get_metrics(request: Request) -> Response:
    """Counters and gauges for Prometheus (docs/gateway.md lists them)."""
    app = request.app
    registry = getattr(app.state, "metrics_registry", None)
    if registry is None:
        registry = app.state.metrics_registry = registry_for(
            lambda: getattr(app.state, "gateway", None), lambda: _extra(app)
        )
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)
