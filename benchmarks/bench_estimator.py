"""Estimator throughput: ``stabplat`` in six-accelerometer mode at 5 kHz beside VQF.

Prints two lines, medians over ``--repeats`` runs on the same simulated data (a ship scenario,
5 kHz), in this process, one core:

    estimator.sixacc samples_per_s=N vqf_samples_per_s=M ratio=R
    estimator.sixacc_chunk50 samples_per_s=N50 ratio=R50

``stabplat`` is fed in chunks of ``--chunk`` samples (first line) and of 50 samples, what the
gateway hands it per call (second line); VQF (``vqf.VQF.updateBatch``, its C++ real-time
filter) gets the pair-averaged triad in one batch, and both ratios are to its median of this
run. Targets (issue 16): N ≥ 200 000 samples/s and R ≥ 0.25.
"""
from __future__ import annotations

import argparse
import statistics
import time


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="stabplat bench estimator")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--chunk", type=int, default=5000, help="samples per update() call")
    parser.add_argument("--scenario", default="ship")
    args = parser.parse_args(argv)

    import numpy as np

    from estimator import make_estimator, pair_average
    from simulator.offline import simulate

    rate = 5000.0
    run = simulate(args.scenario, args.seconds, seed=1, rate_hz=rate)
    n = len(run.t)
    lever = tuple(run.meta["lever_arm_m"])
    lat = float(run.meta["latitude_deg"])

    def throughput(chunk: int) -> float:
        """Samples per second of one run fed ``chunk`` samples per call."""
        est = make_estimator("stabplat", rate_hz=rate, lever_arm_m=lever, latitude_deg=lat)
        start = time.perf_counter()
        for i in range(0, n, chunk):
            est.update(run.t[i : i + chunk], run.gyro[i : i + chunk], run.acc[i : i + chunk])
        return n / (time.perf_counter() - start)

    throughput(args.chunk)  # the kernels compiled or loaded from the cache, not timed
    ours = [throughput(args.chunk) for _ in range(args.repeats)]
    small = [throughput(50) for _ in range(args.repeats)]

    from vqf import VQF

    triad = np.ascontiguousarray(pair_average(run.acc))
    gyro = np.ascontiguousarray(run.gyro)
    theirs: list[float] = []
    for _ in range(args.repeats):
        f = VQF(1.0 / rate)
        start = time.perf_counter()
        f.updateBatch(gyro, triad)
        theirs.append(n / (time.perf_counter() - start))

    n_ours = statistics.median(ours)
    n_vqf = statistics.median(theirs)
    print(
        f"estimator.sixacc samples_per_s={n_ours:.0f} vqf_samples_per_s={n_vqf:.0f} "
        f"ratio={n_ours / n_vqf:.3f}"
    )
    n_small = statistics.median(small)
    print(f"estimator.sixacc_chunk50 samples_per_s={n_small:.0f} ratio={n_small / n_vqf:.3f}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
