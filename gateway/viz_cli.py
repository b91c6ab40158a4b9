"""``stabplat export`` (a recording to MCAP and CSV) and ``stabplat allan`` (Allan deviation).

Both need the ``viz`` extra (``mcap``; ``allantools`` and ``matplotlib``); without it they say
so and exit 2. Heavy imports happen in the handlers.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["register"]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "export",
        help="convert a .stabrec recording to MCAP and/or the CSV formats",
        description=(
            "Play a raw recording (stabplat run --record) through the gateway's pipeline as fast "
            "as it goes and write OUT.mcap (wire bytes, imu, attitude, servo and health "
            "channels, JSON with schemas: Foxglove opens it) and/or, with --csv DIR, "
            "DIR/sensors.csv and DIR/estimate.csv (docs/formats.md)."
        ),
    )
    p.add_argument("recording", help="the .stabrec file")
    p.add_argument("out", nargs="?", help="the MCAP file to write")
    p.add_argument("--csv", metavar="DIR", help="write sensors.csv and estimate.csv into DIR")
    p.add_argument("--config", metavar="FILE", help="TOML settings (estimator, calibration)")
    p.set_defaults(func=_export)

    a = subparsers.add_parser(
        "allan",
        help="Allan deviation of each gyro and accelerometer of a sensors.csv",
        description=(
            "Overlapping Allan deviation (allantools) of every gyro and accelerometer column of "
            "a sensors.csv (docs/formats.md), with the angle/velocity random walk read off at "
            "tau = 1 s and the bias instability at the curve's minimum; writes a PNG plot."
        ),
    )
    a.add_argument("sensors", help="sensors.csv (t, gyro_x.., acc_..)")
    a.add_argument("--plot", metavar="PNG", help="plot file (default: allan.png beside the CSV)")
    a.add_argument("--json", action="store_true", help="print the figures as JSON")
    a.set_defaults(func=_allan)


def _export(args: argparse.Namespace) -> int:
    if args.out is None and args.csv is None:
        print("stabplat export: give OUT.mcap, --csv DIR, or both")
        return 2
    try:
        if args.out is not None:
            from gateway.mcap_sink import require_mcap

            require_mcap()
        from gateway.export import export_recording

        overrides = {"config_file": args.config} if args.config else {}
        result = export_recording(args.recording, args.out, args.csv, overrides)
    except (RuntimeError, ValueError, OSError) as exc:  # RecordingError is a ValueError
        print(f"stabplat export: {exc}")
        return 2
    print(json.dumps(result, indent=2))
    return 0


def _allan(args: argparse.Namespace) -> int:
    try:
        from gateway.allan import allan_report, format_report

        report = allan_report(args.sensors, args.plot)
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"stabplat allan: {exc}")
        return 2
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
