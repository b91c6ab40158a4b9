"""The views as pure functions, the start-up phase REST shows, and the bridge's dependencies."""

from __future__ import annotations

import ast
import dataclasses
import math
import threading
from pathlib import Path

import numpy as np
import pytest
from gateway_fakes import FakeBoard
from gateway_helpers import make_settings, serve, wait_for

from estimator.core import Estimate
from gateway import models as m
from gateway import views
from gateway.commands import CommandCounters
from gateway.pipeline import Batch, QueuedListener
from gateway.runtime import STARTING_KERNELS
from gateway.service import Gateway, _f32_deg
from gateway.settings import GatewaySettings
from gateway.timesync import ClockEstimate

ROOT = Path(__file__).resolve().parents[2]
CLOCK = m.ClockInfo(offset_s=1.7e9, drift_ppm=0.0, bins=3)


def _batch(gimbal_rad: tuple[float, float, float], euler_deg: tuple[float, float, float]) -> Batch:
    n = 4
    t = np.arange(n) / 5000.0
    estimate = Estimate(
        t=t,
        q=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        euler_deg=np.tile(euler_deg, (n, 1)),
        sigma_deg=np.full((n, 3), 0.1),
        rate=np.zeros((n, 3)),
        drift=np.full((n, 3), math.radians(1.0 / 3600.0)),
        tilt_sigma_deg=np.full(n, 0.1),
    )
    return Batch(
        t_board_s=t,
        gyro=np.zeros((n, 3)),
        acc=np.zeros((n, 6)),
        gimbal=np.tile(gimbal_rad, (n, 1)),
        motor=np.zeros((n, 3)),
        status=np.zeros(n, dtype=np.uint16),
        estimate=estimate,
        clock=ClockEstimate(offset_s=0.0, drift_ppm=0.0, bins=3),
        arrival_mono=0.0,
        index=0,
    )


def test_azimuth_is_published_in_plus_minus_180() -> None:
    # the encoder gives azimuth in [0, 2π): just below 2π is just below zero
    batch = _batch((0.01, -0.02, 2 * math.pi - 1e-4), (1.0, 2.0, 359.99))
    servo = views.servo("d", batch, "angle", [], CLOCK)
    assert math.isclose(servo.gimbal_deg[2], math.degrees(-1e-4), abs_tol=1e-9)
    assert math.isclose(servo.gimbal_deg[0], math.degrees(0.01), abs_tol=1e-9)
    attitude = views.attitude("d", batch, CLOCK, "running")
    assert attitude is not None
    # built without validation: the same JSON as the validated model
    validated = m.Attitude.model_validate(attitude.model_dump())
    assert validated.model_dump_json() == attitude.model_dump_json()
    for built in (servo, views.clock_info(ClockEstimate(0.5, -3.25, 7), 1.7e9)):
        again = type(built).model_validate(built.model_dump())
        assert again.model_dump_json() == built.model_dump_json()
    assert math.isclose(attitude.euler_deg[2], -0.01, abs_tol=1e-9)
    drift = views.drift("d", batch, CLOCK)
    assert drift is not None and math.isclose(drift.drift_dph[0], 1.0, rel_tol=1e-9)
    # tracking error against an azimuth of 179 with the platform at -179: 2°, not 358°
    commanded = m.Commanded(
        mode=m.SetpointMode.ANGLE,
        roll=m.AxisCommand(angle_deg=1.0, rate_dps=0.0, frame=m.AxisFrame.LOCK),
        pitch=m.AxisCommand(angle_deg=2.0, rate_dps=0.0, frame=m.AxisFrame.LOCK),
        azimuth=m.AxisCommand(angle_deg=179.0, rate_dps=0.0, frame=m.AxisFrame.LOCK),
        ttl_s=None,
        acked=True,
        t_host=0.0,
    )
    turned = attitude.model_copy(update={"euler_deg": (1.0, 2.0, -179.0)})
    state = views.state("d", turned, drift, servo, commanded)
    assert state.tracking_error_deg is not None
    assert np.allclose(state.tracking_error_deg, (0.0, 0.0, -2.0))
    assert views.state("d", turned, drift, servo, None).tracking_error_deg is None


def test_gimbal_rate_takes_the_short_way_across_the_wrap() -> None:
    batch = _batch((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    gimbal = np.zeros((4, 3))
    gimbal[0] = (math.pi - 0.001, -0.2, 2 * math.pi - 0.001)  # azimuth just below 2π ...
    gimbal[-1] = (-math.pi + 0.002, -0.1, 0.002)  # ... then just past it
    span = float(batch.t_board_s[-1] - batch.t_board_s[0])
    turned = dataclasses.replace(batch, gimbal=gimbal)
    assert np.allclose(turned.gimbal_rate(), np.array([0.003, 0.1, 0.003]) / span, rtol=1e-9)
    assert not dataclasses.replace(batch, t_board_s=np.zeros(4)).gimbal_rate().any()


def test_board_parameters_read_as_the_numbers_they_were_set_to() -> None:
    assert _f32_deg(float(np.float32(math.radians(45.0)))) == 45.0
    assert _f32_deg(float(np.float32(math.radians(12.5)))) == 12.5
    assert math.isclose(_f32_deg(3.0), math.degrees(3.0), abs_tol=1e-4)


def test_counters_become_dicts_one_way() -> None:
    counters = CommandCounters(sent=3, acked=2)
    assert views.counters_dict(counters)["sent"] == 3
    assert views.counters_dict({"a": 1}) == {"a": 1}
    listener = QueuedListener("x", lambda item: None)
    listener.submit(1)
    assert views.counters_dict(listener) == listener.counters()
    assert views.counters_dict(listener)["submitted"] == 1
    with pytest.raises(TypeError):
        views.counters_dict(3)


def test_rest_answers_while_the_gateway_is_still_starting(tmp_path: Path) -> None:
    release = threading.Event()
    board = FakeBoard()

    def slow(settings: GatewaySettings) -> Gateway:  # as a first start compiling kernels
        release.wait(30)
        return Gateway(settings, source=(lambda: board, "fake", None), zenoh=False)

    with serve(make_settings(tmp_path), slow, wait_for_gateway=False) as served:
        c = served.client
        health = c.get("/health")
        assert health.status_code == 503
        assert health.json()["reasons"] == [STARTING_KERNELS]
        state = c.get("/state")
        assert state.status_code == 503 and STARTING_KERNELS in state.text
        release.set()
        wait_for(lambda: c.get("/health").status_code == 200, timeout=30)
        assert c.get("/state").json()["attitude"] is not None


def test_the_zenoh_bridge_and_the_views_know_no_service() -> None:
    for name in ("zenoh_bridge", "views", "events"):
        tree = ast.parse((ROOT / "gateway" / f"{name}.py").read_text())
        imported = {
            node.module
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module is not None
        } | {
            alias.name
            for node in ast.walk(tree)
            if isinstance(node, ast.Import)
            for alias in node.names
        }
        assert not {"gateway.service", "gateway.runtime", "gateway.api"} & imported, name


def test_with_a_followed_azimuth_the_locked_angles_are_measured_in_the_base_heading_frame() -> None:
    # a level base heading 40° (ENU), gimbals at roll 0, pitch 10, azimuth 30: the table leans
    # 10° relative to the base's heading, which is what `pitch 10 lock, azimuth follow` asks
    from estimator import quaternion as quat

    gimbal = np.radians([0.0, 10.0, 30.0])
    q = quat.multiply(quat.from_euler([0.0, 0.0, math.radians(40.0)]), quat.from_euler(gimbal))
    world = np.degrees(quat.to_euler(q))
    assert abs(world[0]) > 5.0  # about East/North it is not "roll 0"
    batch = _batch((float(gimbal[0]), float(gimbal[1]), float(gimbal[2])), tuple(world))  # type: ignore[arg-type]
    servo = views.servo("d", batch, "angle", [], CLOCK)
    attitude = views.attitude("d", batch, CLOCK, "running")
    assert attitude is not None
    attitude = attitude.model_copy(update={"q": tuple(float(v) for v in q)})
    follow = m.AxisCommand(angle_deg=30.0, rate_dps=0.0, frame=m.AxisFrame.FOLLOW)
    commanded = m.Commanded(
        mode=m.SetpointMode.ANGLE,
        roll=m.AxisCommand(angle_deg=0.0, rate_dps=0.0, frame=m.AxisFrame.LOCK),
        pitch=m.AxisCommand(angle_deg=10.0, rate_dps=0.0, frame=m.AxisFrame.LOCK),
        azimuth=follow, ttl_s=None, acked=True, t_host=0.0,
    )
    state = views.state("d", attitude, None, servo, commanded)
    assert state.tracking_error_deg is not None
    assert np.allclose(state.tracking_error_deg, (0.0, 0.0, 0.0), atol=1e-9)
    # with the azimuth locked, the same attitude is measured about East/North
    locked = commanded.model_copy(update={"azimuth": follow.model_copy(
        update={"frame": m.AxisFrame.LOCK})})
    state = views.state("d", attitude, None, servo, locked)
    assert state.measured_deg is not None
    assert np.allclose(state.measured_deg[:2], world[:2], atol=1e-9)
