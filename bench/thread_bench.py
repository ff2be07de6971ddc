"""Two controllers on two threads against one controller on one thread (issue 12 item 15).

``Controller.step`` releases the GIL around the core step, so two threads stepping two
controllers overlap their core steps; what stays serial is the Python-side call overhead. The
script reports the wall time of ``N`` steps on one thread, of ``N`` steps on each of two threads
at once, and their ratio (1.0 = perfect overlap, 2.0 = fully serial), as medians over
interleaved repeats in one process. On a machine with fewer than two idle cores the ratio
cannot go below what the cores allow.

    .venv/bin/python bench/thread_bench.py [--steps 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import numpy as np

import nsb

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])


def run(controller: nsb.Controller, steps: int) -> None:
    out = np.zeros(7)
    dq = np.full(7, 0.01)
    q = Q0.copy()
    for _ in range(steps):
        controller.step(q, dq, out=out)


def one(steps: int) -> float:
    c = nsb.Controller()
    start = time.perf_counter()
    run(c, steps)
    return time.perf_counter() - start


def two(steps: int) -> float:
    controllers = [nsb.Controller(), nsb.Controller()]
    threads = [threading.Thread(target=run, args=(c, steps)) for c in controllers]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    singles, pairs = [], []
    for _ in range(args.repeat):
        singles.append(one(args.steps))
        pairs.append(two(args.steps))
    s, p = statistics.median(singles), statistics.median(pairs)
    print(f"one thread, {args.steps} steps: {s * 1e3:.1f} ms ({s / args.steps * 1e6:.2f} µs/step)")
    print(f"two threads, {args.steps} steps each: {p * 1e3:.1f} ms")
    print(f"ratio two/one: {p / s:.2f} (1.0 = full overlap, 2.0 = serial)")


if __name__ == "__main__":
    main()
