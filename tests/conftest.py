"""Shared simulator runs for the estimator and evaluation tests (each simulated once)."""
from __future__ import annotations

import functools
from typing import Any

import pytest


@functools.lru_cache(maxsize=16)
def _simulate(scenario: str, duration_s: float, seed: int, rate_hz: float) -> Any:
    from simulator.offline import simulate

    return simulate(scenario, duration_s, seed, rate_hz=rate_hz)


@pytest.fixture(scope="session")
def sim_run() -> Any:
    """``sim_run(scenario, duration_s, seed=1, rate_hz=5000.0) -> SimRun`` (cached)."""

    def get(scenario: str, duration_s: float, seed: int = 1, rate_hz: float = 5000.0) -> Any:
        return _simulate(scenario, float(duration_s), int(seed), float(rate_hz))

    return get
