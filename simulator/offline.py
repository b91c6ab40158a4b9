"""Offline runs: the full closed loop as fast as possible, with the truth beside the sensors.

`simulate` advances an `Engine` in blocks (setpoint events split the blocks), converts the
quantised raw codes to SI with the nominal calibration, exactly as the gateway does with the
codes it reads from the wire, and returns a `SimRun`. `SimRun.write` produces the files of
docs/formats.md. Nothing here opens a port or a socket.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from estimator.offline_io import progress_bar, write_csv
from simulator.engine import EARTH_RATE_RAD_S, GRAVITY_M_S2, Block, Engine
from simulator.errors import ScenarioError
from simulator.scenarios import make_scenario

__all__ = ["FORMAT_VERSION", "SimRun", "simulate"]

FloatArray = npt.NDArray[np.float64]
FORMAT_VERSION = 1
_BLOCK = 8192
_DEG = math.pi / 180.0

# Decimals written per column (docs/formats.md): far below one ADC code of every sensor
# (gyro 5.1e-3 rad/s, accelerometer 0.27 m/s²) and below 1e-9 of the truth.
_T_DECIMALS = 7
_GYRO_DECIMALS = 9
_ACC_DECIMALS = 7
_TRUTH_DECIMALS = 12

SENSOR_COLUMNS_SIX = ["t", "gyro_x", "gyro_y", "gyro_z"] + [
    f"acc_{a}{s}" for a in "xyz" for s in "pn"
]
SENSOR_COLUMNS_TRIAD = ["t", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z"]
TRUTH_COLUMNS = [
    "t", "qw", "qx", "qy", "qz", "rate_x", "rate_y", "rate_z", "drift_x", "drift_y", "drift_z",
]


@dataclass(eq=False)
class SimRun:
    """One offline run. Shapes (N = samples):

    t (N,) s; gyro (N, 3) rad/s and acc (N, 6) m/s² (order xp, xn, yp, yn, zp, zn): the
    quantised codes through the nominal calibration; truth_q (N, 4) platform -> reference;
    truth_rate (N, 3) rad/s, true inertial rate in the platform frame (a perfect gyro);
    truth_drift (N, 3) rad/s, the gyro bias process (constant + Gauss–Markov) in the output;
    truth_force (N, 3) m/s², specific force at the centre, platform frame; gimbal (N, 3) rad,
    true gimbal angles; board_q (N, 4), the board's own attitude estimate; encoder (N, 3) rad
    and motor (N, 3) codes as the board sent them; meta: see docs/formats.md.
    """

    t: FloatArray
    gyro: FloatArray
    acc: FloatArray
    truth_q: FloatArray
    truth_rate: FloatArray
    truth_drift: FloatArray
    truth_force: FloatArray
    gimbal: FloatArray
    board_q: FloatArray
    encoder: FloatArray
    motor: npt.NDArray[np.int16]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        m = self.meta
        return (
            f"SimRun(scenario={m.get('scenario')!r}, seed={m.get('seed')}, "
            f"samples={len(self)}, rate_hz={m.get('rate_hz')})"
        )

    @property
    def acc_center(self) -> FloatArray:
        """(N, 3) m/s²: the pair averages (a + a')/2, a triad at the centre (eq. 2: the lever
        arm terms cancel in radial sensing)."""
        return 0.5 * (self.acc[:, 0::2] + self.acc[:, 1::2])

    @property
    def pair_difference(self) -> FloatArray:
        """(N, 3) m/s²: Δa_i = a(G'_i) - a(G_i), sensor at -L_i minus sensor at +L_i;
        = 2 L_i (sum of the squares of the other two rates) for a rigid body."""
        return self.acc[:, 1::2] - self.acc[:, 0::2]

    def write(
        self,
        out_dir: str | Path,
        acc: Literal["six", "triad"] = "six",
        progress: bool = False,
    ) -> Path:
        """Write sensors.csv, truth.csv and meta.json into out_dir (created if needed).

        acc="six" writes the six accelerometers (acc_xp..acc_zn); acc="triad" the pair
        averages as one centre triad (acc_x, acc_y, acc_z). Returns the directory.
        """
        if acc not in ("six", "triad"):
            raise ValueError(f"acc must be 'six' or 'triad', got {acc!r}")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        n = len(self)
        bar = progress_bar(2 * n, "write", progress)
        try:
            if acc == "six":
                cols, acc_data = SENSOR_COLUMNS_SIX, self.acc
            else:
                cols, acc_data = SENSOR_COLUMNS_TRIAD, self.acc_center
            dec = [_T_DECIMALS] + [_GYRO_DECIMALS] * 3 + [_ACC_DECIMALS] * acc_data.shape[1]
            write_csv(out / "sensors.csv", cols, (self.t, self.gyro, acc_data), dec, bar)
            dec = [_T_DECIMALS] + [_TRUTH_DECIMALS] * 10
            write_csv(
                out / "truth.csv", TRUTH_COLUMNS,
                (self.t, self.truth_q, self.truth_rate, self.truth_drift), dec, bar,
            )
        finally:
            if bar is not None:
                bar.close()
        meta = dict(self.meta)
        meta["accelerometers"] = acc
        meta["columns"] = {"sensors": cols, "truth": TRUTH_COLUMNS}
        (out / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        return out


def _meta(engine: Engine, scenario: str, duration_s: float, n: int) -> dict[str, Any]:
    p = engine.params
    return {
        "format_version": FORMAT_VERSION,
        "scenario": scenario,
        "seed": engine.seed,
        "duration_s": duration_s,
        "samples": n,
        "rate_hz": engine.rate_hz,
        "lever_arm_m": list(p.lever_arm_m),
        "latitude_deg": p.latitude_deg,
        "gravity_m_s2": GRAVITY_M_S2,
        "earth_rate_rad_s": EARTH_RATE_RAD_S,
        "frames": {
            "reference": "ENU (X east, Y north, Z up)",
            "quaternion": "Hamilton, scalar first, platform -> reference",
            "euler": "R = Rx(roll) Ry(pitch) Rz(azimuth)",
            "accelerometers": "xp, xn, yp, yn, zp, zn; each senses along +axis",
        },
        "calibration": engine.calibration.to_dict(),
        "sensor_models": {
            "gyro": _asdict(p.gyro),
            "acc": _asdict(p.acc),
            "adc": _asdict(p.adc),
            "gyro_realised": engine.gyros.to_dict(),
            "acc_realised": engine.accs.to_dict(),
        },
        "gimbal": _asdict(p.gimbal),
        "servo": _asdict(p.servo),
        "mode": p.mode,
    }


def _asdict(obj: Any) -> dict[str, Any]:
    from dataclasses import asdict

    return asdict(obj)


def simulate(
    scenario: str,
    duration_s: float,
    seed: int,
    rate_hz: float = 5000.0,
    progress: bool = False,
    **scenario_params: Any,
) -> SimRun:
    """Run `scenario` (a name of SCENARIOS) for duration_s at rate_hz, full closed loop.

    scenario_params override the scenario's dataclass fields (see simulator.SCENARIOS).
    Deterministic: the same arguments give the same arrays, bit for bit.
    """
    if not (isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s > 0):
        raise ScenarioError(f"duration_s must be a positive number, got {duration_s!r}")
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ScenarioError(f"rate_hz must be a positive number, got {rate_hz!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ScenarioError(f"seed must be a whole number >= 0, got {seed!r}")
    params = make_scenario(scenario, **scenario_params)
    engine = Engine(params, seed=seed, rate_hz=rate_hz)
    n = int(round(duration_s * rate_hz))
    if n < 1:
        raise ScenarioError("duration_s * rate_hz must be at least one sample")
    blk = Block.empty(n)
    cal = engine.calibration
    gyro = np.empty((n, 3))
    acc = np.empty((n, 6))
    encoder = np.empty((n, 3))
    events = [(int(round(e.t_s * rate_hz)), e) for e in params.events(duration_s)]
    bar = progress_bar(n, f"sim {scenario}", progress)
    pos = 0
    try:
        while pos < n:
            while events and events[0][0] <= pos:
                _, ev = events.pop(0)
                engine.set_setpoint(ev.mode, ev.target_deg, ev.lock, degrees=True)
            stop = min(n, pos + _BLOCK)
            if events:
                stop = min(stop, max(events[0][0], pos + 1))
            part = engine.advance(stop - pos, blk.view(pos, stop))
            # SI exactly as the gateway computes it from the wire codes (block-wise: in cache)
            gyro[pos:stop] = cal.gyro_si(part.gyro)
            acc[pos:stop] = cal.acc_si(part.acc)
            encoder[pos:stop] = cal.encoder_rad(part.encoder)
            if bar is not None:
                bar.update(stop - pos)
            pos = stop
    finally:
        if bar is not None:
            bar.close()
    return SimRun(
        t=np.arange(n) / rate_hz,
        gyro=gyro,
        acc=acc,
        truth_q=blk.q,
        truth_rate=blk.rate,
        truth_drift=blk.drift,
        truth_force=blk.force,
        gimbal=np.ascontiguousarray(blk.gimbal[:, :3]),
        board_q=blk.board_q,
        encoder=encoder,
        motor=blk.motor,
        meta=_meta(engine, scenario, float(duration_s), n),
    )
