"""The gateway as one object: it runs the link, pipeline, command sender and Zenoh bridge.

The parts are built and wired by the composition root (``gateway.runtime.build_gateway``) and
given to :class:`Gateway`, which enters and leaves them in order. It is a context manager
(entered by FastAPI's lifespan, or by a test) and the domain API both REST and Zenoh call:
``setpoint``, ``mode``, ``patch_config`` and the views ``state``, ``health``, ``stats``,
``capabilities``. It raises domain errors (``gateway.errors``); turning them into HTTP status
codes is the REST layer's job.

It never opens anything at import time, and never exits on a link fault.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from contextlib import AbstractContextManager, ExitStack
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from gateway import audit, views
from gateway import models as m
from gateway.commands import CommandOutcome
from gateway.errors import ConfigError, NotReadyError, SetpointLimitError
from gateway.events import board_mode_of
from gateway.feedback import (
    FeedbackGate,
    attitude_reference,
    drift_correction,
    gyro_calibration,
    stale_reference_renewal,
)
from gateway.pipeline import Batch, EstimatorLike, InlineListener
from gateway.security import Refusals
from gateway.settings import RUNTIME_SECTIONS, GatewaySettings, persist_sections
from gateway.transports import Transport
from protocol.calibration import Calibration
from protocol.errors import CalibrationError
from protocol.messages import (
    AttitudeReference,
    AxisSetpoint,
    BoardMode,
    DriftCorrection,
    GetParam,
    GyroCalibration,
    ModeCommand,
    Setpoint,
    Status,
)
from protocol.messages import ModeAction as WireModeAction
from protocol.messages import SetpointMode as WireSetpointMode
from protocol.params import Param

if TYPE_CHECKING:
    from gateway.runtime import GatewayParts

__all__ = ["Gateway", "Publisher", "make_calibration", "make_estimator_factory", "wall_offset"]

log = logging.getLogger(__name__)

_WIRE_MODE = {
    m.SetpointMode.STOW: WireSetpointMode.STOW,
    m.SetpointMode.NEUTRAL: WireSetpointMode.NEUTRAL,
    m.SetpointMode.ANGLE: WireSetpointMode.ANGLE,
    m.SetpointMode.RATE: WireSetpointMode.RATE,
}
_WIRE_ACTION = {
    m.ModeAction.ARM: WireModeAction.ARM,
    m.ModeAction.DISARM: WireModeAction.DISARM,
    m.ModeAction.EMERGENCY_STOP: WireModeAction.EMERGENCY_STOP,
    m.ModeAction.CLEAR_FAULTS: WireModeAction.CLEAR_FAULTS,
}  # REALIGN is no board mode action: it sends an AttitudeReference (submit_mode)
# An estimator this far behind the telemetry is failing (a block is 10 ms by default).
ESTIMATE_LAG_S = 2.0
REALIGN_ACK_TIMEOUT_S = 1.0  # per attempt: a realign waits this long for its ack at least
_FIELDS = ("q", "euler_deg", "sigma_deg", "rate", "drift")  # of an estimate, all finite
# Default frames, as gimbal users expect: roll and pitch held level, azimuth follows the base.
_DEFAULT_FRAMES = (m.AxisFrame.LOCK, m.AxisFrame.LOCK, m.AxisFrame.FOLLOW)


def wall_offset() -> float:
    """Unix time minus monotonic time, now (maps monotonic instants to host wall time)."""
    return time.time() - time.monotonic()


def _make_calibration(settings: GatewaySettings) -> Calibration:
    try:
        cal = Calibration.from_dict(settings.calibration) if settings.calibration else Calibration()
    except (CalibrationError, ValueError, TypeError) as exc:
        raise ConfigError(f"calibration: {exc}") from exc
    if settings.geometry.lever_arm_m is not None:
        data = cal.to_dict()
        data["lever_arm_m"] = list(settings.geometry.lever_arm_m)
        cal = Calibration.from_dict(data)
    return cal


make_calibration = _make_calibration  # public: the start-up reads the lever arm from it


def make_estimator_factory(
    settings: GatewaySettings, cal: Calibration
) -> Callable[[float], EstimatorLike]:
    """``factory(rate_hz)``: a fresh estimator of the configured method and geometry."""
    from estimator import make_estimator

    method = settings.estimator.method
    latitude = settings.estimator.latitude_deg
    l1, l2, l3 = (float(x) for x in cal.lever_arm_m)
    lever = (l1, l2, l3)

    def factory(rate_hz: float) -> EstimatorLike:
        return make_estimator(  # type: ignore[no-any-return]
            method, rate_hz=rate_hz, lever_arm_m=lever, latitude_deg=latitude
        )

    return factory


_f32_deg = views.f32_deg  # the name its tests use


class Publisher(Protocol):
    """What the gateway knows of a publisher the composition root attached (the Zenoh
    bridge): a context manager, entered after the parts it reads and left before them."""

    waiting_for: str | None  # why it cannot publish yet (health says it), or None

    @property
    def busy(self) -> bool: ...  # work in hand or queued (REST yields to it)

    def __enter__(self) -> Any: ...
    def __exit__(self, *exc: object) -> Any: ...
    def counters(self) -> dict[str, dict[str, int]]: ...
    def apply_rates(self) -> None: ...


class Gateway:
    """Everything ``stabplat run`` runs, as one context manager.

    The parts (link, command sender, pipeline, board events, recorder) are built and wired by
    the composition root, :func:`gateway.runtime.build_gateway`, and given here as
    ``parts``; ``Gateway(settings, source=..., zenoh=...)`` is its shorthand (the root builds
    the parts, and attaches the Zenoh bridge when ``zenoh``).
    """

    def __init__(
        self,
        settings: GatewaySettings,
        *,
        source: tuple[Callable[[], Transport], str, Any] | None = None,
        zenoh: bool = True,
        parts: GatewayParts | None = None,
    ) -> None:
        shorthand = parts is None
        if parts is None:
            from gateway.runtime import build_parts

            parts = build_parts(settings, source)
        self.settings = settings
        self.device = settings.device_name
        self.source_name, self.sim_board = parts.source_name, parts.sim_board
        self.link, self.sender, self.pipeline = parts.link, parts.sender, parts.pipeline
        self.calibration, self.events = parts.calibration, parts.events
        self.recorder = parts.recorder
        self.replay = parts.replay
        self.zenoh: Any = None  # the Zenoh bridge, once attached (attach_zenoh)
        self._publishers: list[Publisher] = []
        # Feedback to the board (drift, attitude reference) is a listener of its own (the root
        # adds it to the pipeline). It takes an estimated block only when something is due (a
        # few times a second), on the reader thread, and hands the command to the sender; it
        # costs nothing when off and PATCH /config switches it live.
        self.feedback_listener: InlineListener[Batch] = InlineListener(
            "drift-correction", self._track, accept=self._feedback_due
        )
        self._lock = threading.Lock()
        self.commanded: m.Commanded | None = None
        self._in_flight: list[m.Commanded] = []  # sent, not yet acked or refused
        self._axes = [m.AxisCommand(angle_deg=0.0, rate_dps=0.0, frame=f) for f in _DEFAULT_FRAMES]
        self._drift_next = 0.0
        self._reference_next = 0.0
        self._drift_sent: tuple[float, float, float] | None = None  # what the board holds
        self._calibration_next = 0.0
        self._calibration_sent: tuple[float, ...] | None = None  # the board's gyro δM
        self._drift_lock = threading.Lock()
        self.feedback_gate = FeedbackGate()
        self.feedback_counters = {
            "drift_sent": 0, "references_sent": 0, "calibration_sent": 0, "untrusted": 0
        }
        self._stack = ExitStack()
        self.started_mono = time.monotonic()
        self._config_lock = threading.Lock()
        self._snapshots: dict[str, tuple[Any, ...]] = {}
        self._state_json: tuple[Any, Any, Any, bytes] | None = None  # inputs and the bytes
        self.refusals = Refusals()  # commands refused for want of authority (gateway.security)
        if shorthand:
            from gateway.runtime import wire

            wire(self, zenoh=zenoh)

    def attach_zenoh(self, bridge: Publisher) -> None:
        """Take the Zenoh bridge as a publisher (the root wired it to the pipeline already)."""
        self.zenoh = bridge
        self._publishers.append(bridge)

    # --- lifecycle --------------------------------------------------------------------------

    def __enter__(self) -> Gateway:
        with ExitStack() as stack:
            stack.enter_context(self.link)
            stack.enter_context(self.sender)
            self.feedback_listener.start()
            stack.callback(self.feedback_listener.stop)
            if self.recorder is not None:  # stops after the pipeline: every read is written
                stack.enter_context(self.recorder)
            for publisher in self._publishers:
                stack.enter_context(publisher)
            # Every command's audit record (gateway.audit) goes out on the events key too.
            audit.add_sink(self._publish_audit)
            stack.callback(audit.remove_sink, self._publish_audit)
            stack.enter_context(self.pipeline)
            self._stack = stack.pop_all()
        log.info("gateway %s on %s", self.device, self.source_name)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def _publish_audit(self, record: dict[str, Any]) -> None:
        self.events.publish(record)

    def attach(self, resource: AbstractContextManager[Any]) -> Any:
        """Enter ``resource`` now and close it with the gateway, before the parts it uses."""
        return self._stack.enter_context(resource)

    # --- feedback to the board (docs/gateway.md, "Pointing feedback") --------------------------

    def _feedback_enabled(self) -> bool:
        c = self.settings.commands
        return c.send_drift_correction or c.send_attitude_reference

    def _feedback_due(self, batch: Batch) -> bool:
        """On the reader thread: whether ``_track`` would send anything for this block (so the
        other blocks, nearly all of them, cost no thread hand-off)."""
        if batch.estimate is None:
            return False
        c, now = self.settings.commands, time.monotonic()
        return (c.send_drift_correction and now >= self._drift_next) or (
            c.send_attitude_reference and now >= self._reference_next
        )

    def _estimator_view(self) -> tuple[str, NDArray[np.float64]]:
        """(state, drift σ (3,) rad/s) of the estimator in use now."""
        estimator = self.pipeline.estimator
        return str(estimator.state), estimator.drift_sigma

    def _track(self, batch: Batch) -> None:
        """One estimated block: the trusted drift at drift_hz, the attitude of its last sample
        at attitude_reference_hz. An untrusted estimate (aligning, after an estimator reset,
        σ too wide) sends nothing: the board keeps what it was last sent."""
        if batch.estimate is None or not self.link.up:
            return
        c = self.settings.commands
        now = time.monotonic()
        if c.send_drift_correction and now >= self._drift_next:
            state, drift_sigma = self._estimator_view()
            with self._drift_lock:  # never after the zero that switching off sends
                command = drift_correction(
                    batch.estimate, state, drift_sigma, self.feedback_gate, self._drift_sent
                )
                # Trusted or not, the next look is one period on: an estimate that is not
                # trusted yet (its drift sigma still wide, often for minutes) costs one look
                # a period, not one every block.
                self._drift_next = now + 1.0 / self.settings.publish.drift_hz
                if command is None:
                    self.feedback_counters["untrusted"] += 1
                elif self.settings.commands.send_drift_correction:
                    self._drift_sent = command.drift
                    self.sender.submit(command, retries=0, periodic=True)
                    self.feedback_counters["drift_sent"] += 1
        if c.send_gyro_calibration and now >= self._calibration_next:
            estimator = self.pipeline.estimator
            calibration = gyro_calibration(
                estimator.gyro_scale_misalignment, estimator.gyro_scale_sigma,
                str(estimator.state), self.feedback_gate, self._calibration_sent,
            )
            self._calibration_next = now + 1.0 / self.settings.publish.drift_hz
            if calibration is not None:  # none trusted (a platform that never turns): quiet
                self._calibration_sent = calibration.correction
                self.sender.submit(calibration, retries=0, periodic=True)
                self.feedback_counters["calibration_sent"] += 1
        if c.send_attitude_reference and now >= self._reference_next:
            state = str(self.pipeline.estimator.state)
            reference = attitude_reference(
                batch.estimate, state, self.feedback_gate, tilt_only=not c.reference_azimuth
            )
            self._reference_next = now + 1.0 / c.attitude_reference_hz  # as the drift's
            if reference is None:
                self.feedback_counters["untrusted"] += 1
            else:
                # the next one follows within 1/attitude_reference_hz: no retries
                self.sender.submit(reference, retries=0, periodic=True)
                self.feedback_counters["references_sent"] += 1

    def submit_realign(self) -> Future[CommandOutcome]:
        """Re-anchor the board on the newest estimate now (the ``realign`` mode action).

        Raises :class:`NotReadyError` when there is no trusted estimate to anchor on. A
        reference that grew stale on the way (a loaded host) is sent again, within the
        command's retries, from the newest estimate (``feedback.stale_reference_renewal``),
        and its ack is waited for at least ``REALIGN_ACK_TIMEOUT_S`` per attempt."""

        def newest() -> AttitudeReference | None:
            batch = self.pipeline.latest_estimated
            state, _ = self._estimator_view()
            tilt_only = not self.settings.commands.reference_azimuth
            if batch is None:
                return None
            return attitude_reference(
                batch.estimate, state, self.feedback_gate, tilt_only=tilt_only
            )

        reference = newest()
        if reference is None:
            raise NotReadyError(
                f"no trusted attitude estimate to realign on (estimator "
                f"{self._estimator_view()[0]}); retry once the estimator is running"
            )
        # a user's action, not the 5 Hz stream: on a loaded host its ack may come late
        timeout_s = max(self.sender.ack_timeout_s, REALIGN_ACK_TIMEOUT_S)
        return self.sender.submit(
            reference, timeout_s=timeout_s, renew=stale_reference_renewal(newest)
        )

    def on_connect(self) -> None:
        """The link (re)connected (on the reader thread)."""
        if self.replay:  # the recording holds the live board's answers already
            return
        # Ask the board for its parameter table: its angle and rate limits tighten ours.
        self.sender.submit(GetParam(param=Param.ALL))

    def on_status(self, status: Status) -> None:
        """On the reader thread: say what changed, and drop a setpoint no longer in force."""
        events = self.events.observe(status)
        if not events:
            return
        mode = BoardMode(status.mode)
        raised = {e.fault for e in events if e.kind == "fault_raised"}
        with self._lock:
            commanded = self.commanded
            if commanded is None:
                return
            awaited = {board_mode_of(c.mode) for c in self._in_flight}
            if "SETPOINT_EXPIRED" in raised:
                reason = f"its ttl of {commanded.ttl_s:g} s ran out"
            elif "HEARTBEAT_LOST" in raised:
                reason = "the board lost the gateway's heartbeat"
            elif mode != board_mode_of(commanded.mode) and mode not in awaited:
                faults = f" ({', '.join(sorted(f for f in raised if f))})" if raised else ""
                reason = f"the board left {board_mode_of(commanded.mode).name.lower()}{faults}"
            else:
                return
            self.commanded = None
        self.events.setpoint_cleared(
            f"the {commanded.mode.value} setpoint is no longer in force: {reason}; "
            f"board mode {mode.name.lower()}"
        )

    def effective_limits(self) -> dict[str, m.AxisCapability]:
        """Per axis, the configured limits narrowed by the board's own (when it reported them)."""
        return views.axis_limits(self.settings.limits, self.pipeline.board.params)

    # --- commands ------------------------------------------------------------------------------

    def _merged_axes(self, request: m.SetpointRequest) -> list[m.AxisCommand]:
        limits = self.effective_limits()
        problems: list[str] = []
        merged: list[m.AxisCommand] = []
        for i, name in enumerate(m.AXES):
            current = self._axes[i]
            target: m.AxisTarget | None = getattr(request, name)
            lim = limits[name]
            angle = (
                current.angle_deg
                if target is None or target.angle_deg is None
                else target.angle_deg
            )
            rate = (
                current.rate_dps if target is None or target.rate_dps is None else target.rate_dps
            )
            frame = current.frame if target is None or target.frame is None else target.frame
            if (
                target is not None
                and target.angle_deg is not None
                and not (lim.min_deg <= target.angle_deg <= lim.max_deg)
            ):
                problems.append(
                    f"{name}.angle_deg={target.angle_deg:g} is outside "
                    f"[{lim.min_deg:g}, {lim.max_deg:g}]"
                )
            if (
                target is not None
                and target.rate_dps is not None
                and abs(target.rate_dps) > lim.max_rate_dps
            ):
                problems.append(
                    f"{name}.rate_dps={target.rate_dps:g} exceeds ±{lim.max_rate_dps:g}"
                )
            merged.append(m.AxisCommand(angle_deg=angle, rate_dps=rate, frame=frame))
        if problems:
            raise SetpointLimitError("setpoint refused (not clipped): " + "; ".join(problems))
        return merged

    def submit_setpoint(
        self, request: m.SetpointRequest
    ) -> tuple[Future[CommandOutcome], m.Commanded]:
        """Validate and send; the returned future resolves on the board's ack.

        Raises :class:`SetpointLimitError` (nothing sent) when a value is outside the limits.
        """
        with self._lock:
            axes = self._merged_axes(request)
            mode = request.mode
            wire_axes = []
            for axis in axes:
                if mode is m.SetpointMode.ANGLE:
                    target = math.radians(axis.angle_deg)
                elif mode is m.SetpointMode.RATE:
                    target = math.radians(axis.rate_dps)
                else:
                    target = 0.0
                wire_axes.append(AxisSetpoint(target=target, lock=axis.frame is m.AxisFrame.LOCK))
            ttl_ms = 0 if request.ttl_s is None else max(1, round(request.ttl_s * 1000))
            wire = Setpoint(mode=_WIRE_MODE[mode], axes=tuple(wire_axes), ttl_ms=ttl_ms)  # type: ignore[arg-type]
            commanded = m.Commanded(
                mode=mode,
                roll=axes[0],
                pitch=axes[1],
                azimuth=axes[2],
                ttl_s=request.ttl_s,
                acked=False,
                t_host=time.time(),
            )
            self._in_flight.append(commanded)
            future = self.sender.submit(wire)

        def done(f: Future[CommandOutcome]) -> None:
            with self._lock:
                self._in_flight.remove(commanded)
                if f.exception() is None:
                    self._axes = axes
                    self.commanded = commanded.model_copy(update={"acked": True})

        future.add_done_callback(done)
        return future, commanded

    def submit_mode(self, request: m.ModeRequest) -> Future[CommandOutcome]:
        if request.action is m.ModeAction.REALIGN:
            return self.submit_realign()
        return self.sender.submit(ModeCommand(action=_WIRE_ACTION[request.action]))

    # --- configuration -------------------------------------------------------------------------

    def config_view(self) -> dict[str, Any]:
        """The runtime-tunable sections, as JSON-ready dicts."""
        data = self.settings.model_dump(mode="json", include=set(RUNTIME_SECTIONS))
        if data.get("calibration") is None:
            data["calibration"] = self.calibration.to_dict()
        return data

    def patch_config(self, patch: dict[str, Any]) -> dict[str, Any]:
        """Validate ``patch`` (sections of RUNTIME_SECTIONS), apply it, persist it."""
        unknown = set(patch) - set(RUNTIME_SECTIONS)
        if unknown:
            raise ConfigError(
                f"cannot change {sorted(unknown)} at run time; changeable: {list(RUNTIME_SECTIONS)}"
            )
        with self._config_lock:
            current = self.settings.model_dump(exclude={"http"})
            merged = dict(current)
            for key, value in patch.items():
                if isinstance(value, dict) and isinstance(current.get(key), dict):
                    merged[key] = _merge(current[key], value)
                else:
                    merged[key] = value
            try:
                new = GatewaySettings.model_validate(
                    {**merged, "http": self.settings.http}, context=None
                )
            except ValidationError as exc:
                raise ConfigError(_validation_text(exc)) from exc
            cal = _make_calibration(new)
            factory = make_estimator_factory(new, cal)
            try:
                factory(self.pipeline.sample_rate_hz)  # fail here, not in the reader
            except Exception as exc:
                raise ConfigError(f"estimator: {exc}") from exc
            persist_sections(
                new.config_file,
                {
                    k: new.model_dump(mode="json", include={k})[k]
                    for k in patch
                    if k in RUNTIME_SECTIONS
                },
            )
            with self._drift_lock:
                was_correcting = self.settings.commands.send_drift_correction
                self.settings = new
                if was_correcting and not new.commands.send_drift_correction:
                    # Off means the board runs uncorrected again, not on a frozen estimate.
                    self.sender.submit(DriftCorrection(drift=(0.0, 0.0, 0.0)))
                    self._drift_sent = None
                if self._calibration_sent is not None and not new.commands.send_gyro_calibration:
                    self.sender.submit(GyroCalibration(correction=(0.0,) * 9))  # nominal again
                    self._calibration_sent = None
            self.calibration = cal
            if {"estimator", "geometry", "calibration"} & set(patch):
                self.pipeline.reconfigure(cal, factory)
                self.pipeline.update_samples = new.estimator.update_samples
            if "publish" in patch:
                for publisher in self._publishers:
                    publisher.apply_rates()
            c = new.commands
            self.sender.ack_timeout_s, self.sender.retries = c.ack_timeout_s, c.retries
            self.sender.heartbeat_hz = c.heartbeat_hz
        return self.config_view()

    def data_path_busy(self) -> bool:
        """Whether the reader, the feedback or a publisher is working or has work queued: REST
        yields to them (``gateway.api.state.YieldToDataPath``), which share this interpreter."""
        return (
            self.pipeline.busy
            or self.feedback_listener.busy
            or any(p.busy for p in self._publishers)
        )

    # --- views (gateway.views builds them; these gather the inputs and keep snapshots) ------

    def _snapshot(self, key: str, source: object, build: Callable[[], Any]) -> Any:
        """``build()`` once per ``source`` object (a batch): REST readers and the Zenoh
        publisher share the model built for the newest batch instead of each building one."""
        held = self._snapshots.get(key)
        if held is not None and held[0] is source:
            return held[1]
        value = build()
        self._snapshots[key] = (source, value)
        return value

    def clock_info(self, batch: Batch | None = None) -> m.ClockInfo:
        est = batch.clock if batch is not None else self.pipeline.clock.estimate
        return views.clock_info(est, wall_offset())

    def estimator_state(self) -> str:
        return str(self.pipeline.estimator.state)

    def attitude(self, batch: Batch | None = None, row: int = -1) -> m.Attitude | None:
        """The attitude of row ``row`` of ``batch`` (default: the newest of the newest)."""
        batch = batch or self.pipeline.latest_estimated
        if batch is None or batch.estimate is None:
            return None
        if row not in (-1, len(batch.estimate.t) - 1):  # an older row: the Zenoh catch-up
            if not _finite_estimate(batch.estimate):
                return None
            state = self.estimator_state()
            return views.attitude(self.device, batch, self.clock_info(batch), state, row)
        return self._snapshot(  # type: ignore[no-any-return]
            "attitude",
            batch,
            lambda: (
                views.attitude(self.device, batch, self.clock_info(batch), self.estimator_state())
                if _finite_estimate(batch.estimate)
                else None
            ),  # a failing estimator (health says so) is no attitude, never a 500
        )

    def drift(self, batch: Batch | None = None) -> m.Drift | None:
        batch = batch or self.pipeline.latest_estimated
        if batch is None or batch.estimate is None:
            return None
        return self._snapshot(  # type: ignore[no-any-return]
            "drift",
            batch,
            lambda: (
                views.drift(self.device, batch, self.clock_info(batch))
                if _finite_estimate(batch.estimate)
                else None
            ),
        )

    def board_mode(self, batch: Batch | None = None) -> BoardMode | None:
        """The board's mode: its last STATUS, else the mode bits of the newest samples."""
        status = self.pipeline.board.status
        if status is not None:
            return status.mode
        batch = batch or self.pipeline.latest
        return batch.board_mode if batch is not None else None

    def servo(self, batch: Batch | None = None) -> m.Servo | None:
        """Of ``batch``, or for readers the snapshot of the newest batch at most
        1/``publish.servo_hz`` old (the samples change every read, 500 times a second)."""
        if batch is None:
            latest = self.pipeline.latest
            held = self._snapshots.get("servo")
            if latest is None:
                return None
            if held is not None and time.monotonic() - held[2] < 1.0 / self._servo_hz():
                return held[1]  # type: ignore[no-any-return]
            batch = latest
        held = self._snapshots.get("servo")
        if held is not None and held[0] is batch:
            return held[1]  # type: ignore[no-any-return]
        mode = self.board_mode(batch)
        value = views.servo(
            self.device,
            batch,
            mode.name.lower() if mode is not None else "unknown",
            self.pipeline.board_faults(),
            self.clock_info(batch),
        )
        self._snapshots["servo"] = (batch, value, time.monotonic())
        return value

    def _servo_hz(self) -> float:
        return self.settings.publish.servo_hz

    def state(self) -> m.State:
        parts = (self.attitude(), self.drift(), self.servo(), self.commanded)
        held = self._snapshots.get("state")
        if held is not None and all(a is b for a, b in zip(held[0], parts, strict=True)):
            return held[1]  # type: ignore[no-any-return]
        value = views.state(self.device, *parts)
        self._snapshots["state"] = (parts, value)
        return value

    def state_json(self) -> bytes:
        """``state()`` as JSON, serialised once per new state (``GET /state`` sends this).

        Answered from the last bytes while their inputs are the same objects (the newest
        estimated block, the servo snapshot while fresh, the setpoint in force): a reader's
        request then costs a few comparisons."""
        held = self._state_json
        estimated, servo = self.pipeline.latest_estimated, self._snapshots.get("servo")
        if (
            held is not None
            and held[0] is estimated
            and held[1] is servo
            and held[2] is self.commanded
            and servo is not None
            and time.monotonic() - servo[2] < 1.0 / self._servo_hz()
        ):
            return held[3]
        commanded = self.commanded
        state = self.state()
        body: bytes = self._snapshot("state_json", state, lambda: state.model_dump_json().encode())
        self._state_json = (estimated, self._snapshots.get("servo"), commanded, body)
        return body

    def health(self) -> m.Health:
        p = self.pipeline
        mode = self.board_mode()
        extra = [r for r in (self._estimator_problem(),) if r]
        extra.extend(p.waiting_for for p in self._publishers if p.waiting_for)
        return views.health(
            self.device,
            extra_reasons=extra,
            link_up=self.link.up,
            link_name=self.source_name,
            link_error=self.link.last_error,
            rates=p.rates.rates(),
            last_frame_age_s=p.last_frame_age(),
            board_mode=mode.name.lower() if mode is not None else "unknown",
            board_faults=p.board_faults(),
            estimator_state=self.estimator_state(),
            limits=self.settings.health,
            zenoh=self.zenoh is not None,
            clock=self.clock_info(),
            remedy=self.events.remedy(),
            board_events=self.events.counts,
            recent_events=self.events.history()[-5:],
        )

    def _estimator_problem(self) -> str | None:
        """Why the estimator gives nothing usable while telemetry flows, or ``None``."""
        p = self.pipeline
        latest, estimated = p.latest, p.latest_estimated
        errors = p.counters.estimator_errors
        if estimated is not None and estimated.estimate is not None:
            if not _finite_estimate(estimated.estimate):
                return "estimator failing: its output is not finite (check the calibration)"
            lag = latest.arrival_mono - estimated.arrival_mono if latest is not None else 0.0
            if lag > ESTIMATE_LAG_S:
                return f"estimator failing: no estimate for {lag:.1f} s ({errors} errors, see log)"
        elif latest is not None and errors:
            return f"estimator failing: no estimate yet ({errors} errors, see the log)"
        return None

    def stats(self) -> m.Stats:
        link = views.counters_dict(self.link.status())
        link.pop("down_since", None)
        counters = views.counters_dict
        publishers = {
            "drift-correction": {**counters(self.feedback_listener), **self.feedback_counters}
        }
        if self.recorder is not None:
            publishers["recorder"] = counters(self.recorder)
        for publisher in self._publishers:
            publishers.update(publisher.counters())  # one entry per key it publishes
        publishers["security"] = counters(self.refusals)
        return views.stats(
            self.device,
            uptime_s=time.monotonic() - self.started_mono,
            decoder=self.pipeline.decoder.stats,
            link=link,
            pipeline=self.pipeline.counters,
            publishers=publishers,
            commands=self.sender.counters,
            clock=self.clock_info(),
        )

    def capabilities(self) -> m.Capabilities:
        return views.capabilities(
            self.device, self.effective_limits(), self.pipeline.sample_rate_hz
        )

    def __repr__(self) -> str:
        return f"Gateway(device={self.device!r}, link={self.link!r}, sender={self.sender!r})"


def _finite_estimate(estimate: Any) -> bool:
    """Whether an estimate is usable: samples, all finite (attitude, sigma, rate, drift)."""
    try:
        if len(estimate.t) == 0:
            return False
        # The fields' values side by side, one isfinite: a third of the cost of a sum per
        # field under np.errstate (entering and leaving it costs more than the sums).
        values = [np.asarray(getattr(estimate, k), dtype=np.float64).reshape(-1) for k in _FIELDS]
        return bool(np.isfinite(np.concatenate(values)).all())
    except (AttributeError, TypeError, ValueError):
        return False


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _validation_text(exc: ValidationError) -> str:
    return "; ".join(
        f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
    )
