"""Wall time of the whole experiment: every run (by default both variants with both book-keeping
modes, 4 × 30 s simulated at 1 kHz), with and without the MCAP logs (no other output files),
alternating so that machine load hits both alike.

Usage: ``.venv/bin/python bench/experiment_bench.py [--repeat N] [--duration S]``. Prints each
repetition and the median; the target is < 10 s for the default experiment. Run it from outside
the repository's ``python/`` folder's reach (it imports the installed ``nsb``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="repetitions (default 5)")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds per run (default 30)")
    args = parser.parse_args()

    from nsb import experiment

    config = experiment.Config(duration=args.duration)
    # Every variant, and with `compare_books` (the default) every variant again with each other
    # book-keeping mode (experiment.run).
    runs = len(config.variants) * (len(experiment.BOOKS) if config.compare_books else 1)
    steps = runs * round(args.duration / 0.001)
    times: dict[bool, list[float]] = {False: [], True: []}
    for i in range(args.repeat):
        for log in (False, True):
            start = time.perf_counter()
            experiment.run(config, log=log)
            times[log].append(time.perf_counter() - start)
            print(f"run {i + 1}/{args.repeat}, MCAP logs {'on ' if log else 'off'}: {times[log][-1]:.3f} s", flush=True)
    for log in (False, True):
        median = statistics.median(times[log])
        print(
            f"experiment ({runs} × {args.duration:g} s simulated, {steps} steps), MCAP logs {'on ' if log else 'off'}: "
            f"median {median:.3f} s, min {min(times[log]):.3f} s, max {max(times[log]):.3f} s over "
            f"{args.repeat} runs; {1e6 * median / steps:.1f} µs per step; real-time factor "
            f"{runs * args.duration / median:.1f}×"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
