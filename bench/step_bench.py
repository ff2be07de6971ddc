"""Median time of ``nsb.Controller.step()`` called from Python against the Rust step alone,
measured in the same process on the same inputs (issue: the Python call may cost at most
2 µs more than the Rust step).

    .venv/bin/python bench/step_bench.py [--repeats 15] [--iterations 20000]

The Rust step alone is timed inside the extension (``nsb._nsb._bench_rust_step``, a loop of
core ``step`` calls with ``std::time::Instant``); the Python call is timed with
``time.perf_counter_ns`` around a loop of ``Controller.step(q, dq, out=buffer)``, the way a
co-simulation calls it. Both loops run interleaved, repeat after repeat, so machine load hits
both alike; the medians over the repeats and their ratio are printed.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import nsb
from nsb import _nsb

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
DQ = np.array([0.1, -0.2, 0.15, 0.1, -0.05, 0.2, 0.1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--iterations", type=int, default=20000)
    args = parser.parse_args()

    rows = []
    for variant in nsb.VARIANTS:
        controller = nsb.Controller(variant=variant)
        out = np.zeros(7)
        controller.step(Q0, DQ, out=out)
        python_times, rust_times, new_array_times = [], [], []
        for _ in range(args.repeats):
            rust_times.append(_nsb._bench_rust_step(controller, Q0, DQ, args.iterations))
            start = time.perf_counter_ns()
            for _ in range(args.iterations):
                controller.step(Q0, DQ, out=out)
            python_times.append((time.perf_counter_ns() - start) * 1e-9 / args.iterations)
            start = time.perf_counter_ns()
            for _ in range(args.iterations):
                controller.step(Q0, DQ)
            new_array_times.append((time.perf_counter_ns() - start) * 1e-9 / args.iterations)
        rust = statistics.median(rust_times)
        python = statistics.median(python_times)
        new_array = statistics.median(new_array_times)
        rows.append((variant, rust, python, new_array))

    print(
        f"{'variant':10} {'Rust step':>12} {'Python step(out=)':>19} {'Python step()':>15} "
        f"{'overhead':>10} {'ratio':>7}"
    )
    for variant, rust, python, new_array in rows:
        print(
            f"{variant:10} {rust * 1e6:10.2f} µs {python * 1e6:17.2f} µs {new_array * 1e6:13.2f} µs "
            f"{(python - rust) * 1e6:8.2f} µs {python / rust:7.2f}"
        )


if __name__ == "__main__":
    main()
