"""Pointing that holds: the feedback loop (drift correction and attitude reference) against the
simulator's TRUE platform attitude, and the realign action over REST and Zenoh.

The loop tests run in-process and faster than real time (`gateway.pointing.run_pointing`: the
emulated board and the estimator joined by real encoded bytes, through the same trust gate as
the gateway). The realign tests run the real gateway on the built-in simulator.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from gateway_helpers import make_settings, serve, wait_for

from gateway.commands import CommandSender
from gateway.errors import CommandRejectedError
from gateway.feedback import FeedbackGate, attitude_reference, frame_end_ticks, gyro_calibration
from gateway.pointing import run_pointing
from protocol import Ack, Decoder
from protocol.messages import AttitudeReference, NackReason

SERVO_MARGIN_DEG = 0.05  # the servo's own share (docs/simulator.md: within 0.03° of its hold)
SIGMAS = 3.0  # the true tilt error stays within 3 σ of the estimator's tilt (plus the servo's)
GOAL_RATIO = 1.2  # closed-loop tilt RMS within 1.2× the estimator's own (docs/accuracy.md)
FROM_S = 3.0  # past the alignment (1 s) and the first levelling


def _bound(run):  # type: ignore[no-untyped-def]
    return SIGMAS * run.tilt_sigma_deg + SERVO_MARGIN_DEG


def test_in_lock_feedback_holds_the_true_error_at_the_estimators_accuracy_and_off_it_grows(
) -> None:
    duration = 45.0
    closed = run_pointing("static", seed=1, duration_s=duration, feedback=True)
    w = closed.window(FROM_S)
    assert np.all(closed.tilt_deg[w] <= _bound(closed)[w]), float(
        np.max(closed.tilt_deg[w] - _bound(closed)[w])
    )
    summary = closed.summary(FROM_S)
    assert summary.tilt_rms_deg <= GOAL_RATIO * summary.estimator_tilt_rms_deg
    assert closed.counters["nacks"] == 0 and closed.counters["references_applied"] > 100
    # a platform that never turns: its gyro scale and misalignment are not observable, and
    # the board keeps the nominal calibration
    assert closed.counters["calibration_sent"] == 0
    assert np.array_equal(closed.board_gyro_correction, np.eye(3))
    # off: the same unit drifts away on its gyros, far beyond the estimator's accuracy
    opened = run_pointing("static", seed=1, duration_s=duration, feedback=False, estimate=False)
    early, late = opened.window(FROM_S, 10.0), opened.window(duration - 5.0)
    assert opened.tilt_deg[late].mean() > opened.tilt_deg[early].mean() + 1.0  # it grows
    assert opened.tilt_deg[late].min() > 2.0 * _bound(closed)[late].max()


def test_realign_moves_the_boards_reference_onto_the_estimate() -> None:
    at = 20.0
    run = run_pointing("static", seed=1, duration_s=26.0, feedback=False, realign_at_s=(at,))
    assert run.counters["realigns"] == 1 and run.counters["references_applied"] == 1
    before = run.window(at - 3.0, at)
    after = run.window(at + 1.0, at + 2.0)  # one host step to arrive, then the servo settles
    assert run.tilt_deg[before].min() > 1.0  # drifted off on the board's own gyros
    # right after, the true error is the estimator's own (then, with no drift correction,
    # it walks off again at the drift rate)
    assert np.all(run.tilt_deg[after] <= _bound(run)[after])
    gap = np.abs(run.tilt_deg[after] - run.estimator_tilt_deg[after])
    assert gap.max() < SERVO_MARGIN_DEG, gap


def test_after_an_estimator_reset_the_board_keeps_its_last_good_drift_correction() -> None:
    # a looser drift gate so that the horizontal drift is trusted within seconds
    gate = FeedbackGate(max_drift_sigma_dps=0.03)
    reset = 12.0
    run = run_pointing(
        "static", seed=1, duration_s=16.0, feedback=True, gate=gate, estimator_reset_at_s=reset
    )
    before = [d for t, d in run.drift_sent if t < reset]
    after = [d for t, d in run.drift_sent if t >= reset]
    assert before, "the drift was never trusted before the reset"
    assert any(abs(c) > 0.0 for c in before[-1][:2])
    # the fresh estimator is not trusted within the 4 s that follow: nothing is sent, and the
    # board still removes the last good drift (docs/gateway.md, "Pointing feedback")
    assert after == []
    assert np.allclose(run.board_drift_correction, before[-1], rtol=0, atol=1e-9)  # nrad/s
    # and it still points: the attitude references resumed with the new estimator
    w = run.window(reset + 2.5)
    assert np.all(run.tilt_deg[w] <= _bound(run)[w])


def test_realign_over_rest_is_acked_and_moves_the_board(tmp_path: Path) -> None:
    settings = make_settings(
        tmp_path,
        simulator={"scenario": "static", "seed": 2},
        commands={"send_attitude_reference": False, "send_drift_correction": False},
    )
    with serve(settings) as served:
        c, gw = served.client, served.gateway
        board = gw.sim_board
        assert board is not None
        wait_for(lambda: c.get("/state").json()["attitude"] is not None, timeout=20)
        wait_for(lambda: gw.pipeline.estimator.state == "running", timeout=20)
        assert board.references_applied == 0  # periodic references are off here
        r = c.post("/mode", json={"action": "realign"})
        assert r.status_code == 200, r.text
        assert r.json()["ok"] is True and r.json()["command"] == "realign"
        # one, or its idempotent resend when the ack came late (docs/protocol.md §8.7)
        assert board.references_applied >= 1
        bad = c.post("/mode", json={"action": "realign_now"})
        assert bad.status_code == 422


class _Stall:
    """A listener that, once armed, holds the reader on the next estimated block until
    released: the gateway's host falling behind its board (a loaded machine)."""

    name = "stall"

    def __init__(self) -> None:
        self.armed = threading.Event()
        self.holding = threading.Event()
        self.release = threading.Event()
        self.stale_t_s = math.nan  # board time of the last estimated sample before the stall

    def submit(self, batch) -> None:  # type: ignore[no-untyped-def]
        if batch.estimate is None or not self.armed.is_set() or self.holding.is_set():
            return
        self.stale_t_s = float(batch.t_board_s[-1])
        self.holding.set()
        self.release.wait(timeout=10.0)


def test_realign_from_a_stale_estimate_is_renewed_from_the_newest(tmp_path: Path) -> None:
    # The board keeps 0.51 s of its own attitude history (docs/protocol.md §8.7). Here the
    # host's reader stalls while the board runs on in real time, so the realign's reference is
    # built from an estimate older than that history: the board refuses it (OUT_OF_RANGE), and
    # the gateway sends it again from the newest estimate once the reader has caught up.
    settings = make_settings(
        tmp_path,
        simulator={"scenario": "static", "seed": 4},
        commands={"send_attitude_reference": False, "send_drift_correction": False},
    )
    from gateway.service import Gateway

    with Gateway(settings) as gw:
        board = gw.sim_board
        assert board is not None
        wait_for(lambda: gw.pipeline.estimator.state == "running", timeout=20)
        stall = _Stall()
        gw.pipeline.add_listener(stall)
        stall.armed.set()
        assert stall.holding.wait(timeout=10.0)
        # the board's history has moved past the estimate the reference is built from
        wait_for(lambda: board.time_s > stall.stale_t_s + 0.8, timeout=10)
        sent = gw.sender.counters.sent
        future = gw.submit_realign()
        wait_for(lambda: gw.sender.counters.sent > sent, timeout=5)  # on the board's line
        assert not future.done()  # its answer waits behind the stalled reader
        stall.release.set()
        outcome = future.result(timeout=10)
        assert outcome.ack.ok and outcome.attempts >= 2
        assert gw.sender.counters.renewed >= 1 and gw.sender.counters.nacked >= 1
        assert board.references_applied >= 1
        assert isinstance(outcome.command, AttitudeReference)
        # what the board took is a newer sample than the stale estimate's
        assert outcome.command.ticks != frame_end_ticks(stall.stale_t_s)


def test_renewals_are_bounded_by_the_retries_and_the_nack_carries_its_reason() -> None:
    # the real board in-process: a reference for ticks that were never a frame's last sample
    # is refused as OUT_OF_RANGE, whatever is renewed
    from simulator import Board
    from simulator.transports import InProcessLink

    def never(k: int) -> AttitudeReference:
        return AttitudeReference(ticks=7 + k, q=(1.0, 0.0, 0.0, 0.0))

    with InProcessLink(Board("static", seed=1)) as link:
        sender = CommandSender(link.write, ack_timeout_s=2.0, retries=2)
        decoder = Decoder()
        stop = threading.Event()

        def read() -> None:
            while not stop.is_set():
                for msg in decoder.feed(link.read(4096, 0.05)):
                    if isinstance(msg, Ack):
                        sender.on_ack(msg)

        reader = threading.Thread(target=read, daemon=True)
        with sender:
            reader.start()
            try:
                calls: list[int] = []

                def renew_stale(ack: Ack) -> AttitudeReference:
                    calls.append(int(ack.reason))
                    return never(len(calls))

                with pytest.raises(CommandRejectedError, match="OUT_OF_RANGE") as info:
                    sender.submit(never(0), renew=renew_stale).result(timeout=20)
                assert info.value.reason == NackReason.OUT_OF_RANGE
                assert calls == [NackReason.OUT_OF_RANGE] * 2  # one per retry, then the nack
                assert sender.counters.renewed == 2 and sender.counters.nacked == 3

                def renew_none(ack: Ack) -> None:
                    calls.append(int(ack.reason))
                    return None

                with pytest.raises(CommandRejectedError, match="OUT_OF_RANGE"):
                    sender.submit(never(9), renew=renew_none).result(timeout=20)
                assert len(calls) == 3 and sender.counters.renewed == 2
            finally:
                stop.set()
                reader.join(timeout=2)


def test_realign_over_zenoh_is_acked_on_cmd_result(tmp_path: Path) -> None:
    settings = make_settings(
        tmp_path,
        device="pt1",
        simulator={"scenario": "static", "seed": 3},
        commands={"send_attitude_reference": False},
    )
    from gateway.service import Gateway

    with Gateway(settings) as gw:
        board = gw.sim_board
        assert board is not None
        wait_for(lambda: gw.pipeline.estimator.state == "running", timeout=20)
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps(settings.zenoh.listen))
        config.insert_json5("scouting/multicast/enabled", "false")
        with (
            zenoh.open(config) as session,
            session.declare_subscriber("stabplat/pt1/cmd/result") as results,
        ):
            time.sleep(0.5)  # let the subscription propagate
            pub = session.declare_publisher(
                "stabplat/pt1/cmd/mode", congestion_control=zenoh.CongestionControl.BLOCK
            )
            pub.put(json.dumps({"action": "sideways"}))
            refused = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
            assert refused["ok"] is False and refused["attempts"] == 0
            pub.put(json.dumps({"action": "realign"}))
            result = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
            assert result == {**result, "ok": True, "command": "realign"}
            assert result["attempts"] >= 1
            pub.undeclare()
        assert board.references_applied >= 1
        assert math.isfinite(gw.stats().publishers["drift-correction"]["references_sent"])


def test_only_the_observed_gyro_scale_and_misalignment_elements_are_sent() -> None:
    gate = FeedbackGate()
    prior = np.full((3, 3), 1e-3) + np.diag([4e-3] * 3)  # misalignment 1e-3, scale 5e-3
    dm = np.array([[9e-4, 2e-4, -1.1e-3], [3e-4, -2e-3, 1.0e-3], [1e-4, -5e-4, -2.0e-3]])
    sigma = prior.copy()
    sigma[0, 2] = sigma[1, 2] = 0.5e-3  # the column of a turntable's axis has been observed
    assert gyro_calibration(dm, prior, "running", gate) is None  # nothing observed yet
    sent = gyro_calibration(dm, sigma, "running", gate)
    assert sent is not None
    out = np.reshape(sent.correction, (3, 3))
    assert out[0, 2] == dm[0, 2] and out[1, 2] == dm[1, 2]
    assert np.count_nonzero(out) == 2  # every other element keeps the board's (zero)
    # an unobserved element keeps what was sent before; a reset estimator sends nothing
    previous = tuple(float(v) for v in np.full(9, 1e-4))
    again = gyro_calibration(dm, sigma, "running", gate, previous)
    assert again is not None and np.reshape(again.correction, (3, 3))[0, 0] == 1e-4
    assert gyro_calibration(dm, sigma, "aligning", gate, previous) is None
    implausible = dm.copy()
    implausible[0, 2] = 0.025  # beyond the plausibility bound (2 %)
    out = np.reshape(gyro_calibration(implausible, sigma, "running", gate).correction, (3, 3))  # type: ignore[union-attr]
    assert out[0, 2] == 0.0 and out[1, 2] == dm[1, 2]


def test_a_lean_held_on_a_yawing_ship_stays_at_the_estimators_tilt_accuracy() -> None:
    # the README's first command (`point_platform.py --pitch 10 --azimuth 30`: roll and pitch
    # locked, azimuth followed) on the ship, which yaws and whose vertical gyro drift nothing
    # observes. The lean is relative to the base's heading (protocol §8.1), so the heading
    # error of the board and of the estimator does not tilt the platform; and the references
    # are gated on the tilt's σ, not on the Euler roll σ that takes in the azimuth's at 10°.
    # (scored from 30 s: on the rolling ship the estimator's own first half-minute is wider
    # than its σ says, docs/accuracy.md; with a lean about East/North the error grew past
    # 1° from 80 s on, 3.4° RMS over 4 minutes)
    run = run_pointing(
        "ship", seed=1, duration_s=100.0, target_deg=(0.0, 10.0, 30.0), lock=(True, True, False)
    )
    w = run.window(30.0)
    assert np.all(run.tilt_deg[w] <= _bound(run)[w]), float(
        np.max(run.tilt_deg[w] - _bound(run)[w])
    )
    summary = run.summary(30.0)
    assert summary.tilt_rms_deg <= GOAL_RATIO * summary.estimator_tilt_rms_deg
    assert run.counters["references_applied"] > 400  # trusted all along, after alignment


def test_a_tilt_only_reference_is_gated_on_the_tilt_sigma_not_on_the_euler_sigma() -> None:
    # held at roll 20°, pitch -30°: an azimuth σ of 20° spreads into the gimbal-order roll and
    # pitch σ, while the vertical itself is known to 0.1°
    gate = FeedbackGate()
    q = quat_from_euler_deg(20.0, -30.0, 180.0)
    estimate = SimpleNamespace(
        t=np.array([1.0]), q=q[None], sigma_deg=np.array([[9.0, 6.0, 20.0]]),
        tilt_sigma_deg=np.array([0.1]),
    )
    ref = attitude_reference(estimate, "running", gate)
    assert ref is not None and ref.tilt_only
    # anchoring the azimuth too needs the Euler σ within the gate as before
    assert attitude_reference(estimate, "running", gate, tilt_only=False) is None
    vague = SimpleNamespace(**{**vars(estimate), "tilt_sigma_deg": np.array([7.2])})
    assert attitude_reference(vague, "running", gate) is None


def test_slew_holds_keep_their_references_while_the_azimuth_is_vague() -> None:
    # An estimator started with a 40° azimuth σ: at the tilted holds of the slew scenario its
    # roll and pitch σ (gimbal-order Euler angles) are far beyond the gate's 5° per axis, as
    # the azimuth σ of a long run becomes; the references still go, on the tilt σ, and the
    # closed loop stays at the estimator's accuracy
    run = run_pointing(
        "slew", seed=1, duration_s=11.0, estimator_params={"initial_azimuth_sigma_deg": 40.0}
    )
    w = run.window(FROM_S)
    assert np.max(run.azimuth_sigma_deg[w]) > 20.0  # what spreads into the Euler roll/pitch σ
    expected = int(np.sum(run.t_s >= 1.2))  # every host step past the alignment
    assert run.counters["references_sent"] >= expected - 2, (run.counters, expected)
    summary = run.summary(FROM_S)
    assert summary.tilt_rms_deg <= GOAL_RATIO * summary.estimator_tilt_rms_deg


def quat_from_euler_deg(roll: float, pitch: float, azimuth: float) -> np.ndarray:
    from estimator import quaternion as quat

    return np.asarray(quat.from_euler(np.radians([roll, pitch, azimuth])), dtype=np.float64)
