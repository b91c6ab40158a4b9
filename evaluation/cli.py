"""``stabplat eval``: every method scored on simulated scenarios or on real recordings.

``--scenario``/``--all`` simulate (:mod:`evaluation.simulated`) and print the comparison table
in the shape of the paper's Table 1, or write docs/accuracy.md; ``--recordings DIR`` scores
every trial folder under DIR against its optical truth (:mod:`evaluation.recordings`), with
``--plot DIR`` a PNG per trial. Heavy modules are imported inside the handlers so that
``stabplat --help`` stays instant. Bad input is one line on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "INSTALL_PEERS"]

# the one command that installs every peer (the `compare` extra of pyproject.toml)
INSTALL_PEERS = "pip install 'stabplat[compare]' (in a source tree: pip install -e '.[compare]')"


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


def _warn_missing_peers(spec: str | None) -> None:
    """Without ``--methods`` every installed peer runs: say which are not installed, and how
    to install them, rather than print a shorter table silently."""
    if spec is not None:
        return
    from .peers import missing_peers

    missing = missing_peers()
    if missing:
        print(f"stabplat eval: note: peer(s) {', '.join(missing)} not installed, so not "
              f"compared; install them with: {INSTALL_PEERS}", file=sys.stderr)


def _output_problem(args: argparse.Namespace) -> str | None:
    """Why an output of ``eval`` could not be written, checked before any run (a table of
    runs takes minutes); ``--plot DIR`` must be a directory or one that can be made."""
    from estimator.offline_io import output_problem

    for path in (args.output, args.results):
        if path and (problem := output_problem(path)):
            return problem
    if args.plot:
        plot = Path(args.plot)
        parent = next((p for p in (plot, *plot.parents) if p.exists()), Path("."))
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            return f"cannot write plots to {plot}: {parent} is not a writable directory"
    return None


def _eval(args: argparse.Namespace) -> int:
    problem = _output_problem(args)
    if problem is not None:
        print(f"stabplat eval: error: {problem}", file=sys.stderr)
        return 2
    if args.recordings:
        return _eval_recordings(args)
    from .simulated import (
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
    _warn_missing_peers(args.methods)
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
                _write_simulated(Path(args.output), _markdown(every, args))
    if args.markdown:
        text = _markdown(_load_results(args.results) if args.results else results, args)
        if args.output:
            _write_simulated(Path(args.output), text)
        else:
            print(text)
    del aggregate, markdown_table, Score  # used through _markdown and _load_results
    return 0


def _eval_recordings(args: argparse.Namespace) -> int:
    """``--recordings DIR``: every trial under DIR scored, a table (or JSON lines) per trial and
    the means, a PNG per trial with ``--plot``, a markdown section with ``--markdown``."""
    from .recordings import find_trials, load_trial, mean_rows, score_trial

    if args.scenario or args.all or args.scenarios or args.report_only:
        print("stabplat eval: error: --recordings does not mix with --scenario/--all",
              file=sys.stderr)
        return 2
    try:
        ours, peers = _split_methods(args.methods)
        folders = find_trials(args.recordings)
    except ValueError as exc:
        print(f"stabplat eval: error: {exc}", file=sys.stderr)
        return 2
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("stabplat eval: error: --plot needs matplotlib: pip install "
                  "'stabplat[plot]' (in a source tree: pip install -e '.[plot]')",
                  file=sys.stderr)
            return 2
    _warn_missing_peers(args.methods)
    from tqdm import tqdm

    results = []
    names = [*ours, *peers]
    if not args.json:
        print(_recording_row("trial", names, None), flush=True)
    for folder in tqdm(folders, desc="trials", unit="trial", disable=not args.progress):
        try:
            trial = load_trial(folder)
        except ValueError as exc:
            print(f"stabplat eval: error: {exc}", file=sys.stderr)
            return 2
        res = score_trial(trial, ours, peers)
        results.append(res)
        if args.json:
            print(json.dumps(res.to_dict()), flush=True)
        else:
            print(_recording_row(res.name, names, {s.method: s.tilt_rms for s in res.scores}),
                  flush=True)
        if args.plot:
            from .plot import plot_trial

            plot_trial(res, args.plot)
    groups = _recording_groups(results)
    if not args.json:
        for label, rs in groups.items():
            print(_recording_row(label, names, mean_rows(rs)))
        cover = [s.within_2sigma for r in results for s in r.scores
                 if s.method == "stabplat" and s.within_2sigma is not None]
        if cover:
            print("stabplat tilt within 2σ per trial: " + " ".join(f"{c:.3f}" for c in cover))
    if args.markdown:
        text = _recordings_markdown(results, groups, names)
        if args.output:
            _replace_section(Path(args.output), _REAL_HEADING, text)
        else:
            print(text)
    return 0


_REAL_HEADING = "# Accuracy on real recordings"


def _recording_groups(results: list[Any]) -> dict[str, list[Any]]:
    """The mean over every trial, and over the undisturbed and disturbed ones where the trial
    names say which (BROAD's naming)."""
    groups: dict[str, list[Any]] = {"mean": list(results)}
    und = [r for r in results if "undisturbed" in r.name]
    dis = [r for r in results if "disturbed" in r.name and "undisturbed" not in r.name]
    if und and dis:
        groups["mean undisturbed"] = und
        groups["mean disturbed"] = dis
    return groups


def _recording_row(label: str, names: list[str], values: dict[str, float] | None) -> str:
    if values is None:
        return f"{label:44s}" + "".join(f"{n:>10s}" for n in names)
    return f"{label[:44]:44s}" + "".join(
        f"{values[n]:10.3f}" if n in values else f"{'-':>10s}" for n in names)


def _recordings_markdown(results: list[Any], groups: dict[str, list[Any]],
                         names: list[str]) -> str:
    from .recordings import mean_rows

    cmd = "stabplat eval " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "stabplat eval"
    lines = [
        _REAL_HEADING,
        "",
        f"Written by `{cmd}`.",
        "",
        "Tilt RMS error (°, the angle between the true and the estimated vertical, heading",
        "ignored) over each trial's `movement` samples, NaN truth skipped; every method with",
        "its default parameters (ours streamed in chunks, the peers on the triad);",
        "'stabplat in 2σ' is the fraction of scored samples whose tilt error is within twice",
        "the reported tilt σ.",
        "",
        "| trial | " + " | ".join(names) + " | stabplat in 2σ |",
        "| --- |" + " --- |" * (len(names) + 1),
    ]
    for r in results:
        by = {s.method: s for s in r.scores}
        cov = by["stabplat"].within_2sigma if "stabplat" in by else None
        lines.append(f"| {r.name} | " + " | ".join(
            f"{by[n].tilt_rms:.3f}" if n in by else "–" for n in names)
            + f" | {'–' if cov is None else f'{cov:.3f}'} |")
    for label, rs in groups.items():
        m = mean_rows(rs)
        lines.append(f"| **{label}** ({len(rs)}) | " + " | ".join(
            f"{m[n]:.3f}" if n in m else "–" for n in names) + " | |")
    return "\n".join(lines) + "\n"


def _write_simulated(path: Path, text: str) -> None:
    """Write the simulator's section (the file's first top-level heading), keeping every other
    top-level section of the file: the real-recordings one that ``--recordings --markdown``
    writes, and hand-written ones (docs/accuracy.md's "Pointing on the simulator")."""
    old = path.read_text(encoding="utf-8").splitlines() if path.is_file() else []
    first = next((i for i, ln in enumerate(old) if ln.startswith("# ")), None)
    rest = next(
        (i for i in range(first + 1, len(old)) if old[i].startswith("# ")), None
    ) if first is not None else None
    tail = old[rest:] if rest is not None else []
    path.write_text(text.rstrip("\n") + ("\n\n" + "\n".join(tail) if tail else "") + "\n",
                    encoding="utf-8")


def _replace_section(path: Path, heading: str, text: str) -> None:
    """Write ``text`` (starting with ``heading``) into ``path`` in place of the section that
    starts with that heading and runs to the next top-level heading (appended if absent)."""
    old = path.read_text(encoding="utf-8") if path.is_file() else ""
    lines = old.splitlines()
    if heading in lines:
        start = lines.index(heading)
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("# ")),
                   len(lines))
        new = lines[:start] + text.rstrip("\n").splitlines() + ([""] + lines[end:]
                                                                  if end < len(lines) else [])
    else:
        new = lines + ([""] if lines else []) + text.rstrip("\n").splitlines()
    path.write_text("\n".join(new) + "\n", encoding="utf-8")


def _load_results(path: str) -> list[Any]:
    """Every run stored in a JSON-lines results file (several writers may append to it)."""
    from .simulated import EvalResult, Score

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
    from estimator.api import METHODS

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
        raise ValueError(f"peer(s) {', '.join(missing)} not installed: {INSTALL_PEERS}")
    return [n for n in names if n in METHODS], [n for n in names if n in PEERS]


def _merge(results: list[Any], new: Any) -> list[Any]:
    """``results`` with ``new``'s scores merged into the run with the same key (or appended)."""
    from .simulated import EvalResult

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
    from .simulated import SCENARIO_NAMES, aggregate, markdown_table

    cmd = "stabplat eval " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "stabplat eval"
    out = [
        "# Accuracy on the simulator",
        "",
        "This section is produced by (the file's other top-level sections are kept as they",
        "are: \"Pointing on the simulator\", written from `stabplat bench pointing`, and",
        "\"Accuracy on real recordings\", written by `stabplat eval --recordings`)",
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
    from .simulated import METHODS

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
    from .simulated import SCENARIO_NAMES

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
    """Add ``eval`` to the ``stabplat`` parser."""
    e = subparsers.add_parser(
        "eval",
        help="compare every estimator on a simulated scenario or on real recordings",
        description="Simulate a scenario (the paper's Table 1) or read recorded trials "
                    "(--recordings) and score gyro, paper, stabplat and the peers.",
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
    e.add_argument("--recordings", default=None, metavar="DIR",
                   help="score every trial folder under DIR (sensors.csv[.gz] with "
                        "truth.csv[.gz]) instead of simulating")
    e.add_argument("--plot", default=None, metavar="DIR",
                   help="with --recordings: a PNG per trial in DIR (needs matplotlib)")
    e.add_argument("--progress", action="store_true")
    e.set_defaults(func=_eval)
