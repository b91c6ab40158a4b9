"""Subcommands of the estimator: ``stabplat estimate`` and ``stabplat eval``.

``estimate`` runs a method over a sensors.csv (docs/formats.md) and writes est.csv; ``eval``
simulates a scenario and prints the comparison table in the shape of the paper's Table 1.
Heavy modules are imported inside the handlers so that ``stabplat --help`` stays instant. Bad
input is reported as one line naming the file line, exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "read_sensors_csv", "write_estimate_csv", "OUTPUT_COLUMNS"]

OUTPUT_COLUMNS = (
    "t", "qw", "qx", "qy", "qz", "roll_deg", "pitch_deg", "azimuth_deg",
    "sigma_roll_deg", "sigma_pitch_deg", "sigma_azimuth_deg", "drift_x", "drift_y", "drift_z",
)
# digits after the point per column (docs/formats.md, "est.csv"): the time as sensors.csv
# writes it, the quaternion and the drift as truth.csv does, degrees to 1e-9 (2e-11 rad)
OUTPUT_DECIMALS = (7, 12, 12, 12, 12, 9, 9, 9, 9, 9, 9, 12, 12, 12)
_GYRO = ("gyro_x", "gyro_y", "gyro_z")
_SIX = ("acc_xp", "acc_xn", "acc_yp", "acc_yn", "acc_zp", "acc_zn")
_TRIAD = ("acc_x", "acc_y", "acc_z")


_READ_STEP = 50_000  # rows between progress updates


class _InputFileError(Exception):
    """A problem with an input file, already phrased for the user."""


def read_sensors_csv(path: str | Path, progress: bool = False) -> tuple[Any, Any, Any]:
    """Read ``t (N,)``, ``gyro (N, 3)`` and ``acc (N, 6)`` or ``(N, 3)`` from a sensors.csv;
    ``progress``: a bar on a terminal.

    Raises ``ValueError`` with the file line (1-based, header = line 1) of the first problem:
    missing columns, a wrong field count, a value that is not a finite number, time that does
    not increase.
    """
    import numpy as np

    from .offline_io import progress_bar

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    lines = text.splitlines()
    if not lines:
        raise ValueError(f"{p}: empty file (no header)")
    header = [h.strip() for h in lines[0].split(",")]
    acc_cols = _SIX if all(c in header for c in _SIX) else _TRIAD
    missing = [c for c in ("t", *_GYRO, *acc_cols) if c not in header]
    if missing:
        raise ValueError(
            f"{p} line 1: missing column(s) {', '.join(missing)} (need t, gyro_x..z and "
            "acc_x..z or acc_xp..acc_zn)"
        )
    idx = [header.index(c) for c in ("t", *_GYRO, *acc_cols)]
    rows = [ln for ln in lines[1:]]
    n = len(rows)
    data = np.empty((n, len(idx)))
    width = len(header)
    bar = progress_bar(n, "read", progress)
    try:
        for i, ln in enumerate(rows):
            if bar is not None and i % _READ_STEP == 0:
                bar.update(min(n, i + _READ_STEP) - i)
            fields = ln.split(",")
            if len(fields) != width:
                if not ln.strip() and i == n - 1:
                    data = data[:i]
                    break
                raise ValueError(f"{p} line {i + 2}: {len(fields)} fields, header has {width}")
            try:
                vals = [float(fields[j]) for j in idx]
            except ValueError:
                bad = next(h for h, j in zip(("t", *_GYRO, *acc_cols), idx, strict=True)
                           if not _is_float(fields[j]))
                raise ValueError(f"{p} line {i + 2}: column {bad} is not a number") from None
            if not all(math.isfinite(v) for v in vals):
                bad, j = next((h, j) for h, j, v in zip(("t", *_GYRO, *acc_cols), idx, vals,
                                                         strict=True) if not math.isfinite(v))
                raise ValueError(
                    f"{p} line {i + 2}: column {bad} is not finite ({fields[j].strip()})"
                )
            data[i] = vals
    finally:
        if bar is not None:
            bar.close()
    if len(data) == 0:
        raise ValueError(f"{p}: no samples after the header")
    t = data[:, 0]
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise ValueError(
            f"{p} line {k + 2}: time {float(t[k])!r} is not after {float(t[k - 1])!r} (unsorted)"
        )
    return t, data[:, 1:4], data[:, 4:]


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def write_estimate_csv(path: str | Path, est: Any, bar: Any = None) -> None:
    """Write an :class:`estimator.Estimate` with :data:`OUTPUT_COLUMNS` in the fixed-point
    format of every stabplat CSV (:data:`OUTPUT_DECIMALS`); ``bar``: a tqdm bar to update."""
    from .offline_io import write_csv

    parts = (est.t, est.q, est.euler_deg, est.sigma_deg, est.drift)
    write_csv(path, OUTPUT_COLUMNS, parts, OUTPUT_DECIMALS, bar)


def _parse_lever(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not three numbers: {text!r}") from None
    if len(vals) != 3 or not all(v > 0 and math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"need three positive lengths L1,L2,L3 in m: {text!r}")
    return vals[0], vals[1], vals[2]


def _parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-")
                out.extend(range(int(a), int(b) + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds like 1-5 or 1,3: {text!r}") from None
    return out


def _estimate(args: argparse.Namespace) -> int:
    from .errors import EstimatorError
    from .offline_io import output_problem, progress_bar

    problem = output_problem(args.output)  # before 47 s of work, not after
    if problem is not None:
        print(f"stabplat estimate: error: {problem}", file=sys.stderr)
        return 2
    show = not args.quiet
    try:
        t, gyro, acc = read_sensors_csv(args.input, progress=show)
    except ValueError as exc:
        print(f"stabplat estimate: error: {exc}", file=sys.stderr)
        return 2
    lever = args.lever_arm
    lat = args.latitude
    meta_path = Path(args.input).with_name("meta.json")
    if meta_path.is_file() and (lever is None or lat is None):
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            lever = lever or tuple(float(v) for v in meta["lever_arm_m"])
            lat = float(meta["latitude_deg"]) if lat is None else lat
        except (ValueError, KeyError, TypeError):
            pass  # a meta.json we cannot use is not an error: the options have defaults
    kw: dict[str, Any] = {"latitude_deg": 0.0 if lat is None else lat}
    if lever is not None:
        kw["lever_arm_m"] = tuple(lever)
    if args.initial_azimuth is not None:
        kw["initial_azimuth_deg"] = args.initial_azimuth
    try:
        est = _estimate_in_chunks(t, gyro, acc, args.method, kw, show)
    except EstimatorError as exc:
        print(f"stabplat estimate: error: {exc}", file=sys.stderr)
        return 2
    bar = progress_bar(len(est), "write", show)
    try:
        write_estimate_csv(args.output, est, bar)
    except (OSError, ValueError) as exc:
        print(f"stabplat estimate: error: cannot write {args.output}: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    return 0


_ESTIMATE_CHUNK = 50_000  # samples per update call: a progress step of ~10 s at 5 kHz


def _estimate_in_chunks(
    t: Any, gyro: Any, acc: Any, method: str, kw: dict[str, Any], progress: bool
) -> Any:
    """:func:`estimator.estimate_offline` fed in chunks, so that a bar can follow it (the
    streaming estimator gives the same estimate for any chunking, the first chunk filling a
    filter block; tests/estimator/test_estimator_streaming.py). The same chunks with or
    without the bar, so the output does not depend on the terminal."""
    import numpy as np

    from .api import make_estimator
    from .core import Estimate
    from .offline_io import progress_bar

    steps = np.diff(t)  # the rate estimate_offline assumes: the median step
    rate_hz = float(1.0 / np.median(steps)) if len(steps) and np.median(steps) > 0 else 100.0
    est = make_estimator(method, rate_hz=rate_hz, **kw)
    size = max(_ESTIMATE_CHUNK, est.block)
    bar = progress_bar(len(t), f"estimate {method}", progress)
    parts = []
    try:
        for start in range(0, len(t), size):
            stop = min(len(t), start + size)
            parts.append(est.update(t[start:stop], gyro[start:stop], acc[start:stop]))
            if bar is not None:
                bar.update(stop - start)
    finally:
        if bar is not None:
            bar.close()
    return Estimate.concatenate(parts)


def _eval(args: argparse.Namespace) -> int:
    from .evaluation import (
        SCENARIO_NAMES,
        EvalResult,
        Score,
        aggregate,
        evaluate,
        format_table,
        markdown_table,
    )

    if args.scenarios:
        scenarios = [x.strip() for x in args.scenarios.split(",") if x.strip()]
    else:
        scenarios = list(SCENARIO_NAMES) if args.all else [args.scenario]
    if not (args.all or args.scenario or args.scenarios or args.report_only):
        print("stabplat eval: error: give --scenario NAME or --all", file=sys.stderr)
        return 2
    seeds = args.seeds if args.seeds is not None else [args.seed]
    try:
        ours, peers = _split_methods(args.methods)
    except ValueError as exc:
        print(f"stabplat eval: error: {exc}", file=sys.stderr)
        return 2
    wanted = set(ours) | set(peers)
    results: list[EvalResult] = []
    if args.results and args.resume:
        results = _load_results(args.results)
    # a stored run counts as done when it holds every method asked for
    done = {(r.scenario, r.seed, r.duration_s) for r in results
            if wanted <= {s.method for s in r.scores}}
    if args.report_only:
        if not args.results:
            print("stabplat eval: error: --report-only needs --results", file=sys.stderr)
            return 2
        scenarios, seeds = [], []
    # seeds outermost: a run cut short still has every scenario
    for seed in seeds:
        for scenario in scenarios:
            if (scenario, seed, args.duration) in done:
                continue
            try:
                res = evaluate(scenario, seed, args.duration, rate_hz=args.rate,
                               methods=ours, peers=peers, progress=args.progress)
            except ValueError as exc:  # ScenarioError is a ValueError
                print(f"stabplat eval: error: {exc}", file=sys.stderr)
                return 2
            results = _merge(results, res)
            if args.results:
                with open(args.results, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(res.to_dict()) + "\n")
            if args.json:
                print(json.dumps(res.to_dict()), flush=True)
            elif not args.markdown:
                print(format_table(res) + "\n", flush=True)
            if args.markdown and args.output:
                every = _load_results(args.results) if args.results else results
                Path(args.output).write_text(_markdown(every, args), encoding="utf-8")
    if args.markdown:
        text = _markdown(_load_results(args.results) if args.results else results, args)
        if args.output:
            Path(args.output).write_text(text, encoding="utf-8")
        else:
            print(text)
    del aggregate, markdown_table, Score  # used through _markdown and _load_results
    return 0


def _load_results(path: str) -> list[Any]:
    """Every run stored in a JSON-lines results file (several writers may append to it)."""
    from .evaluation import EvalResult, Score

    out: list[Any] = []
    p = Path(path)
    if not p.is_file():
        return out
    for ln in p.read_text(encoding="utf-8").splitlines():
        if not ln.strip():
            continue
        d = json.loads(ln)
        scores = [
            Score(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in s.items()})  # type: ignore[arg-type]
            for s in d["scores"]
        ]
        out.append(EvalResult(d["scenario"], d["seed"], d["duration_s"], d["rate_hz"], scores))
    # One run may be stored in several lines (``--methods`` runs some methods at a time, two
    # writers may finish the same run): merge them per method, the last line winning.
    merged: dict[tuple[str, int, float, float], dict[str, Any]] = {}
    for r in out:
        by_method = merged.setdefault((r.scenario, r.seed, r.duration_s, r.rate_hz), {})
        for s in r.scores:
            by_method[s.method] = s
    return [EvalResult(*key, scores=list(by_method.values()))
            for key, by_method in merged.items()]


def _split_methods(spec: str | None) -> tuple[list[str], list[str]]:
    """``--methods a,b,c`` as (our methods, peers); ``None`` is all of ours and every installed
    peer. Unknown names and peers that are not installed are errors that name them."""
    from .api import METHODS
    from .peers import PEERS, available_peers

    if spec is None:
        return list(METHODS), list(available_peers())
    names = [x.strip() for x in spec.split(",") if x.strip()]
    unknown = [n for n in names if n not in METHODS and n not in PEERS]
    if unknown or not names:
        raise ValueError(f"unknown method(s) {', '.join(unknown) or '(none given)'}; choose "
                         f"from {', '.join((*METHODS, *PEERS))}")
    missing = [n for n in names if n in PEERS and n not in available_peers()]
    if missing:
        raise ValueError(f"peer(s) {', '.join(missing)} not installed (pip install '.[compare]')")
    return [n for n in names if n in METHODS], [n for n in names if n in PEERS]


def _merge(results: list[Any], new: Any) -> list[Any]:
    """``results`` with ``new``'s scores merged into the run with the same key (or appended)."""
    from .evaluation import EvalResult

    key = (new.scenario, new.seed, new.duration_s, new.rate_hz)
    out: list[Any] = []
    hit = False
    for r in results:
        if (r.scenario, r.seed, r.duration_s, r.rate_hz) == key:
            by_method = {s.method: s for s in r.scores}
            by_method.update({s.method: s for s in new.scores})
            out.append(EvalResult(*key, scores=list(by_method.values())))
            hit = True
        else:
            out.append(r)
    return out if hit else [*out, new]


def _markdown(results: list[Any], args: argparse.Namespace) -> str:
    from .evaluation import SCENARIO_NAMES, aggregate, markdown_table

    cmd = "stabplat eval " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "stabplat eval"
    out = [
        "# Accuracy on the simulator",
        "",
        "The whole file is produced by",
        "",
        "    stabplat eval --all --seeds 1-5 --duration 900 --markdown \\",
        "        --output docs/accuracy.md --results runs.jsonl --resume",
        "",
        "Several such processes may share one `--results` file (one per core, with different",
        "`--seeds`, or with different `--methods`: the peers do not change when our filter",
        "does, so `--methods stabplat,paper,gyro` re-runs only ours and the stored runs merge",
        "per method); `--report-only` re-renders the file from it. The runs behind this copy",
        "are in `docs/accuracy-runs.jsonl`; it was written by `" + cmd + "`. Each scenario",
        "below lists the seeds and durations that had finished.",
        "",
        "Errors in degrees against simulator truth, scored from t = 1 s (the alignment second).",
        "RMS columns are the root mean square over the seeds of each run's RMS; max columns the",
        "largest over all runs. `stabplat`, `paper`, `gyro` run on the six accelerometers; the",
        "peers on the pair-averaged triad (`madgwick`, `mahony`, `ekf` block-averaged to 200 Hz",
        "because they are pure Python). Our methods know the initial azimuth; each peer has its",
        "heading aligned to the truth once, at t = 5 s. µs/sample: wall time per input sample,",
        "one core of a shared machine (indicative only; `stabplat bench estimator` measures",
        "speed). 'in 2σ': fraction of samples whose error is within 2σ (ours only).",
        "",
    ]
    for scenario in SCENARIO_NAMES:
        rs = [r for r in results if r.scenario == scenario]
        if not rs:
            continue
        seeds = sorted({r.seed for r in rs})
        durs = sorted({r.duration_s for r in rs})
        out.append(f"## {scenario}")
        out.append("")
        dur_text = ", ".join(f"{d:g}" for d in durs)
        out.append(f"Seeds {', '.join(map(str, seeds))}; duration {dur_text} s "
                   f"at {rs[0].rate_hz:g} Hz.")
        out.append("")
        rows = aggregate(rs)
        out.append(markdown_table(rows))
        out.append("")
        out.append(_targets(rows))
        out.append("")
    out += _pooled_coverage(results)
    out += _NOTES
    return "\n".join(out)


def _pooled_coverage(results: list[Any]) -> list[str]:
    """The 2σ coverage of our methods over every stored run of every scenario (each run the
    same weight: all runs of a scenario have as many samples), with the issue's 90-99 % band."""
    from .evaluation import METHODS

    lines: list[str] = []
    for method in METHODS:
        cov = [s.within_2sigma for r in results for s in r.scores
               if s.method == method and s.within_2sigma is not None]
        if not cov:
            continue
        if not lines:
            lines += ["## 2σ coverage across the scenarios", "",
                      "The fraction of samples within 2σ, averaged over all the runs above "
                      f"({len(cov)} runs of {len({r.scenario for r in results})} scenarios, "
                      "each run the same weight), per angle:", "",
                      "| method | roll | pitch | azimuth | all in 90-99 % |",
                      "| --- | --- | --- | --- | --- |"]
        c = [math.fsum(run[a] for run in cov) / len(cov) for a in range(3)]
        band = "yes" if all(0.90 <= v <= 0.99 for v in c) else "**no**"
        lines.append(f"| {method} | {c[0]:.3f} | {c[1]:.3f} | {c[2]:.3f} | {band} |")
    if not lines:
        return []
    lines += _normalised_errors(results)
    return [*lines, ""]


def _normalised_errors(results: list[Any]) -> list[str]:
    """Per scenario, the mean over runs of each run's mean (error/σ)² per angle (``stabplat``)."""
    from .evaluation import SCENARIO_NAMES

    rows = []
    for scenario in SCENARIO_NAMES:
        e = [s.normalised_error for r in results if r.scenario == scenario for s in r.scores
             if s.method == "stabplat" and s.normalised_error is not None]
        if e:
            m = [math.fsum(run[a] for run in e) / len(e) for a in range(3)]
            rows.append(f"| {scenario} | {len(e)} | {m[0]:.2f} | {m[1]:.2f} | {m[2]:.2f} |")
    if not rows:
        return []
    return ["", "A per-sample fraction is a blunt test when most of an error is a constant of the",
            "unit (a drift, a bias): one unit's error is then under 2σ at every sample or at",
            "none. The normalised error `(error/σ)²`, averaged over each run and then over the",
            "runs, is 1 for an honest σ whatever the error's shape, below 1 where σ is wider",
            "than the errors and above 1 where it is narrower (`stabplat`):", "",
            "| scenario | runs | roll | pitch | azimuth |", "| --- | --- | --- | --- | --- |",
            *rows]


_NOTES = [
    "## Reading these tables",
    "",
    "- *Tilt* (the angle between the true and the estimated vertical) is the honest measure of",
    "  levelling. The gimbal roll and pitch errors also contain the azimuth error: the azimuth",
    "  table is the innermost gimbal, so when the platform is tilted an azimuth error moves roll",
    "  and pitch. In `static`, `ship`, `vehicle` and `slew` the platform is held by its servo on",
    "  the board's own drifting estimate and ends up tilted by tens of degrees, so there the",
    "  peers' roll and pitch columns (azimuth aligned once, then free) mostly show their",
    "  azimuth drift, and so can ours.",
    "- Where every accelerometer method sits on the same floor (the accelerometers' own biases",
    "  and axis tilts, 0.2-0.4° per unit: `static`, `turntable`, and `slew` between slews),",
    "  the tilt ranking among `stabplat` and the peers is decided by hundredths of a degree",
    "  and by how each filter's lag happens to combine with the bias of that unit.",
    "- `paper` equals `gyro` wherever the rates stay below about 1 rad/s: there eq. 3 carries",
    "  no information (docs/estimator.md).",
    "- The vertical drift is unobservable on `ship` and `vehicle`; every method's azimuth",
    "  error there is its Z drift times time.",
    "",
]


def _targets(rows: dict[str, dict[str, float]]) -> str:
    """One line checking the issue's targets on aggregated rows (empty if a method is missing)."""
    if "stabplat" not in rows or "paper" not in rows:
        return ""
    ours, paper = rows["stabplat"], rows["paper"]
    best = min(rows, key=lambda m: rows[m]["tilt_rms"])
    third = all(ours[k] <= paper[k] / 3 for k in ("roll_rms", "pitch_rms"))
    az = ours["azimuth_rms"] <= paper["azimuth_rms"]

    def yes(flag: bool) -> str:
        return "yes" if flag else "**no**"

    cover = [ours.get(f"within_2sigma_{a}") for a in ("roll", "pitch", "azimuth")]
    honest = all(c is not None and 0.90 <= c <= 0.99 for c in cover)
    return (
        f"Targets: lowest tilt RMS of all methods: {yes(best == 'stabplat')} (lowest: {best}, "
        f"{rows[best]['tilt_rms']:.4f}°); roll and pitch RMS at most a third of `paper`'s: "
        f"{yes(third)}; azimuth RMS no worse than `paper`'s: {yes(az)} "
        f"({ours['azimuth_rms']:.3f}° against {paper['azimuth_rms']:.3f}°); "
        f"90-99 % of samples within 2σ on every angle: {yes(honest)}."
    )


def register(subparsers: Any) -> None:
    """Add ``estimate`` and ``eval`` to the ``stabplat`` parser."""
    p = subparsers.add_parser(
        "estimate",
        help="estimate attitude and gyro drift from a sensors.csv",
        description="Run an estimator over a sensors.csv (docs/formats.md) and write est.csv.",
    )
    p.add_argument("--input", required=True, help="sensors.csv (triad or six accelerometers)")
    p.add_argument("--output", required=True, help="est.csv to write")
    p.add_argument("--method", default="stabplat", choices=("stabplat", "paper", "gyro"))
    p.add_argument("--lever-arm", type=_parse_lever, default=None, metavar="L1,L2,L3",
                   help="accelerometer lever arms in m (default: meta.json, else nominal)")
    p.add_argument("--latitude", type=float, default=None, metavar="DEG",
                   help="latitude for the Earth rate (default: meta.json, else 0)")
    p.add_argument("--initial-azimuth", type=float, default=None, metavar="DEG",
                   help="azimuth at the first sample (default 0)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (there is none when stderr is not a terminal)")
    p.set_defaults(func=_estimate)

    e = subparsers.add_parser(
        "eval",
        help="compare every estimator on a simulated scenario (the paper's Table 1)",
        description="Simulate a scenario and score gyro, paper, stabplat and the peers.",
    )
    e.add_argument("--scenario", default=None, help="static, ship, vehicle, turntable or slew")
    e.add_argument("--all", action="store_true", help="every scenario")
    e.add_argument("--scenarios", default=None, help="comma-separated list (overrides --all)")
    e.add_argument("--seed", type=int, default=1)
    e.add_argument("--seeds", type=_parse_seeds, default=None, help="e.g. 1-5 (overrides --seed)")
    e.add_argument("--duration", type=float, default=60.0, metavar="S")
    e.add_argument("--rate", type=float, default=5000.0, metavar="HZ")
    e.add_argument("--json", action="store_true", help="one JSON object per run")
    e.add_argument("--markdown", action="store_true", help="docs/accuracy.md tables")
    e.add_argument("--output", default=None, help="file for --markdown (rewritten per run)")
    e.add_argument("--results", default=None, help="JSON-lines file that keeps every run")
    e.add_argument("--resume", action="store_true", help="skip runs already in --results")
    e.add_argument("--report-only", action="store_true",
                   help="simulate nothing: render --markdown from the runs in --results")
    e.add_argument("--methods", default=None, metavar="A,B",
                   help="only these methods and peers (default: all; runs stored with "
                        "--results merge per method)")
    e.add_argument("--progress", action="store_true")
    e.set_defaults(func=_eval)
