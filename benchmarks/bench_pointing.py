"""`stabplat bench pointing`: how well a lock setpoint holds, with and without feedback.

For each scenario, in-process and faster than real time (`gateway.pointing.run_pointing`: the
emulated board and the estimator joined by real encoded bytes, no wall clock), a lock
setpoint is held for `--duration` s (default 900 s at 5 kHz; the slew scenario also gets its
own slews), once closed loop (drift correction and attitude reference from the trusted
estimate, the gateway's defaults) and once open loop (no feedback: the board on its own
gyros), same seed. The commanded attitude is scored against the simulator's TRUE platform
attitude from `--from` s (default 60) on, skipping the first second after each slew:

    pointing.<scenario> tilt_rms_deg=N tilt_max_deg=N azimuth_rms_deg=N growth_deg_per_h=N \
        open_loop_tilt_rms_deg=M            (one line)
    pointing.<scenario>.estimator tilt_rms_deg=E azimuth_rms_deg=A growth_deg_per_h=G \
        closed_over_estimator=R

The tilt is scored at every sample (5 kHz), so the board's cycle between two attitude
references counts uniformly. growth_deg_per_h is the least-squares slope of the closed-loop
tilt error. The second line is the estimator's own error on the closed-loop run, with the
slope of its own tilt error, so the goal (closed-loop tilt RMS within 1.2x the estimator's,
growth below 0.1 deg/h) can be checked from the output, and a closed-loop growth that only
follows the estimator's own slow wander can be told from one the feedback adds.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from gateway.pointing import SCENARIO_LOCKS, run_pointing

SCENARIOS = tuple(SCENARIO_LOCKS)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="stabplat bench pointing", description=__doc__)
    parser.add_argument("--duration", type=float, default=900.0, help="simulated s per run")
    parser.add_argument("--from", dest="from_s", type=float, default=60.0,
                        help="score from this board time on, s")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--rate", type=float, default=5000.0, help="sample rate, Hz")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS),
                        help=f"comma-separated, from {', '.join(SCENARIOS)}")
    parser.add_argument("--reference-hz", type=float, default=5.0,
                        help="attitude reference rate (the gateway's default: 5)")
    parser.add_argument("--reference-azimuth", action="store_true",
                        help="the references anchor the azimuth too (default: tilt only, "
                        "as the gateway sends them)")
    parser.add_argument("--pitch", type=float, default=0.0,
                        help="locked pitch target, deg (default 0: level); a non-zero one is "
                        "printed as pointing.<scenario>.pitch<N>, roll and pitch locked and "
                        "the azimuth followed at 30 deg, as examples/point_platform.py does")
    args = parser.parse_args(argv)
    wanted = [s for s in args.scenarios.split(",") if s]
    unknown = [s for s in wanted if s not in SCENARIOS]
    if unknown or not wanted:
        print(f"bench pointing: unknown scenario {unknown}; choose from {SCENARIOS}",
              file=sys.stderr)
        return 2
    if not args.duration > args.from_s:
        print("bench pointing: --duration must exceed --from", file=sys.stderr)
        return 2
    for scenario in wanted:
        common: dict[str, Any] = {
            "seed": args.seed, "duration_s": args.duration, "rate_hz": args.rate
        }
        label = scenario
        if args.pitch:
            label = f"{scenario}.pitch{args.pitch:g}"
            common.update(target_deg=(0.0, args.pitch, 30.0), lock=(True, True, False))
        closed = run_pointing(
            scenario,
            feedback=True,
            reference_azimuth=args.reference_azimuth,
            reference_hz=args.reference_hz,
            **common,
        ).summary(args.from_s)
        opened = run_pointing(scenario, feedback=False, estimate=False, **common)
        open_tilt = opened.summary(args.from_s).tilt_rms_deg
        print(
            f"pointing.{label} tilt_rms_deg={closed.tilt_rms_deg:.4f} "
            f"tilt_max_deg={closed.tilt_max_deg:.4f} "
            f"azimuth_rms_deg={closed.azimuth_rms_deg:.4f} "
            f"growth_deg_per_h={closed.growth_deg_per_h:.4f} "
            f"open_loop_tilt_rms_deg={open_tilt:.4f}",
            flush=True,
        )
        ratio = closed.tilt_rms_deg / closed.estimator_tilt_rms_deg
        print(
            f"pointing.{label}.estimator tilt_rms_deg={closed.estimator_tilt_rms_deg:.4f} "
            f"azimuth_rms_deg={closed.estimator_azimuth_rms_deg:.4f} "
            f"growth_deg_per_h={closed.estimator_growth_deg_per_h:.4f} "
            f"closed_over_estimator={ratio:.3f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
