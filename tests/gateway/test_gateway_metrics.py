"""``GET /metrics`` scraped over real HTTP and read with prometheus_client's own text parser."""

from __future__ import annotations

import re
from pathlib import Path

import httpx
from gateway_helpers import make_settings, serve, wait_for
from prometheus_client.parser import text_string_to_metric_families

NAME = re.compile(r"^stabplat_[a-z0-9_]+$")
EXPECTED = {
    "stabplat_frames": "counter",
    "stabplat_frames_lost": "counter",
    "stabplat_decoder_crc_errors": "counter",
    "stabplat_link_received_bytes": "counter",
    "stabplat_link_up": "gauge",
    "stabplat_pipeline_samples": "counter",
    "stabplat_pipeline_estimates": "counter",
    "stabplat_publisher_items": "counter",
    "stabplat_commands": "counter",
    "stabplat_last_frame_age_seconds": "gauge",
    "stabplat_estimator_state": "gauge",
    "stabplat_attitude_sigma_degrees": "gauge",
    "stabplat_attitude_rate_degrees_per_second": "gauge",
    "stabplat_gyro_drift_degrees_per_hour": "gauge",
    "stabplat_live_clients": "gauge",
}


def scrape(client: httpx.Client) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    r = client.get("/metrics")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/plain")
    families = list(text_string_to_metric_families(r.text))
    types = {f.name: f.type for f in families}
    for name, kind in EXPECTED.items():
        assert types.get(name) == kind, (name, types.get(name))
    out = {}
    for family in families:
        assert NAME.match(family.name), family.name
        for sample in family.samples:
            assert sample.labels["device"] == "metricsim", sample
            out[sample.name, tuple(sorted(sample.labels.items()))] = sample.value
    return out


def value(samples: dict, name: str, **labels: str) -> float:  # type: ignore[type-arg]
    key = (name, tuple(sorted({"device": "metricsim", **labels}.items())))
    return samples[key]  # type: ignore[no-any-return]


def test_metrics_parse_and_counters_move(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, device="metricsim")
    with serve(settings) as s:
        c = s.client
        wait_for(lambda: c.get("/health").json()["estimator_state"] == "running", timeout=60)
        first = scrape(c)
        assert value(first, "stabplat_estimator_state", state="running") == 1.0
        assert value(first, "stabplat_link_up") == 1.0
        assert 0 < value(first, "stabplat_attitude_sigma_degrees", axis="roll") < 10
        assert value(first, "stabplat_last_frame_age_seconds") < 5
        assert value(first, "stabplat_live_clients") == 0

        assert c.post("/mode", json={"action": "arm"}).status_code == 200
        with c.stream("GET", "/live") as stream:
            lines = stream.iter_lines()  # kept: a dropped iterator closes the stream
            assert next(lines) == "retry: 1000"
            during = scrape(c)
        assert value(during, "stabplat_live_clients") == 1

        def moved() -> dict | None:  # type: ignore[type-arg]
            now = scrape(c)
            grew = all(
                value(now, name) > value(first, name)
                for name in (
                    "stabplat_frames_total",
                    "stabplat_pipeline_samples_total",
                    "stabplat_pipeline_estimates_total",
                    "stabplat_link_received_bytes_total",
                )
            )
            return now if grew else None

        later = wait_for(moved, timeout=10)
        acked = "stabplat_commands_total"
        assert value(later, acked, outcome="acked") > value(first, acked, outcome="acked")
        # nobody subscribes here: the attitude that was due is counted, not built
        zenoh = ("stabplat_publisher_items_total", {"publisher": "zenoh/attitude"})
        name, labels = zenoh
        assert value(later, name, outcome="unmatched", **labels) > value(
            first, name, outcome="unmatched", **labels
        )
        assert value(later, "stabplat_live_clients") == 0
        assert (
            value(later, "stabplat_publisher_items_total", publisher="live", outcome="events") > 0
        )
