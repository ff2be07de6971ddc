"""Time per member-step of ``nsb.ControllerBatch.step`` (1 and 2 threads) against one
``nsb.Controller.step`` per member in a Python loop, for 1, 8, 64 and 512 members, in one
process (issue 17's goals: ≥ 5× per member-step at n ≥ 64 on one thread, ≥ 1.7× more from 2
threads on a 2-core machine).

    .venv/bin/python bench/batch_bench.py [--repeats 7] [--member-steps 20000] [--sizes 1 8 64 512]

Each repeat runs the ways interleaved (loop, batch on 1 thread, batch on 2 threads, and two
1-thread batches of n/2 members each stepped at once in two Python threads) on the same inputs,
so machine load hits all alike; the medians over the repeats and their ratios are printed. The
loop is what a user writes without the batch:
``for i, c in enumerate(controllers): c.step(q[i], dq[i], out=tau[i])``.

The last two ways are the 2-thread figure's yardsticks: the same work on two threads with nothing
shared and no synchronisation but the GIL, which ``step`` releases ("halves"; at small n its GIL
hand-offs make it pessimistic), and on two processes started together, each stepping a 1-thread
batch of n/2 members, with nothing shared at all ("2 procs"). Their speed-up over one thread is
what this machine gives two threads at that moment; the batch's own cost of going parallel is the
gap between them and the 2-thread column.
"""

from __future__ import annotations

import argparse
import multiprocessing
import multiprocessing.connection
import os
import statistics
import threading
import time

import numpy as np

import nsb

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])


def step_repeatedly(
    batch: nsb.ControllerBatch, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, iterations: int
) -> None:
    for _ in range(iterations):
        batch.step(q, dq, out=tau)


def step_on_signal(connection: multiprocessing.connection.Connection, q: np.ndarray, dq: np.ndarray) -> None:
    """A "2 procs" process: its own 1-thread batch of len(q) members; says when it is ready,
    then steps it the number of times each message says and answers when done, until the
    message is 0."""
    batch = nsb.ControllerBatch(nsb.Robot(), len(q), threads=1)
    tau = np.zeros_like(q)
    connection.send(True)
    while iterations := connection.recv():
        step_repeatedly(batch, q, dq, tau, iterations)
        connection.send(True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--member-steps", type=int, default=20000, help="member-steps per way per repeat")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64, 512])
    args = parser.parse_args()

    robot = nsb.Robot()
    print(f"cores: {os.cpu_count()}, load average: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    print(
        f"{'n':>5} {'loop µs':>10} {'batch 1t µs':>12} {'batch 2t µs':>12} "
        f"{'halves µs':>10} {'2 procs µs':>11} {'1t vs loop':>11} {'2t vs 1t':>9} {'halves vs 1t':>13} "
        f"{'2 procs vs 1t':>14}   (µs per member-step, medians)"
    )
    for n in args.sizes:
        rng = np.random.default_rng(n)
        q = Q0 + 0.01 * rng.standard_normal((n, 7))
        dq = 0.05 * rng.standard_normal((n, 7))
        controllers = [nsb.Controller(robot) for _ in range(n)]
        batches = {threads: nsb.ControllerBatch(robot, n, threads=threads) for threads in (1, 2)}
        half = n // 2  # the halves: members [0, half) and [half, n), each a 1-thread batch
        halves = [
            (nsb.ControllerBatch(robot, len(q_part), threads=1), q_part, dq_part, np.zeros_like(q_part))
            for q_part, dq_part in ((q[:half], dq[:half]), (q[half:], dq[half:]))
            if half > 0
        ]
        tau = np.zeros((n, 7))
        rows = [tau[i] for i in range(n)]
        q_rows, dq_rows = list(q), list(dq)
        iterations = max(1, args.member_steps // n)
        # spawn, not fork: this process runs rayon's threads.
        context = multiprocessing.get_context("spawn")
        pipes = [context.Pipe() for _ in halves]
        processes = [
            context.Process(target=step_on_signal, args=(child, q_part, dq_part), daemon=True)
            for (_, child), (_, q_part, dq_part, _) in zip(pipes, halves)
        ]
        for process in processes:
            process.start()
        for parent, _ in pipes:
            parent.recv()  # ready: the processes' start-up is not timed
        times: dict[str, list[float]] = {"loop": [], "1": [], "2": [], "halves": [], "procs": []}
        for _ in range(args.repeats):
            start = time.perf_counter_ns()
            for _ in range(iterations):
                for c, qi, dqi, out in zip(controllers, q_rows, dq_rows, rows):
                    c.step(qi, dqi, out=out)
            times["loop"].append((time.perf_counter_ns() - start) * 1e-3 / (iterations * n))
            for threads, batch in batches.items():
                start = time.perf_counter_ns()
                for _ in range(iterations):
                    batch.step(q, dq, out=tau)
                times[str(threads)].append((time.perf_counter_ns() - start) * 1e-3 / (iterations * n))
            if half > 0:
                workers = [threading.Thread(target=step_repeatedly, args=(*way, iterations)) for way in halves]
                start = time.perf_counter_ns()
                for worker in workers:
                    worker.start()
                for worker in workers:
                    worker.join()
                times["halves"].append((time.perf_counter_ns() - start) * 1e-3 / (iterations * n))
                start = time.perf_counter_ns()
                for parent, _ in pipes:
                    parent.send(iterations)
                for parent, _ in pipes:
                    parent.recv()
                times["procs"].append((time.perf_counter_ns() - start) * 1e-3 / (iterations * n))
        for (parent, _), process in zip(pipes, processes):
            parent.send(0)
            process.join(timeout=60)
        loop, one, two = (statistics.median(times[k]) for k in ("loop", "1", "2"))
        # The yardsticks' (time, ratio) cells; none for n = 1.
        cells = {}
        for way, width in (("halves", 10), ("procs", 11)):
            if times[way]:
                median = statistics.median(times[way])
                cells[way] = (f"{median:{width}.2f}", f"{one / median:{width + 2}.2f}×")
            else:
                cells[way] = (f"{'-':>{width}}", f"{'-':>{width + 3}}")
        times_text = f"{n:5d} {loop:10.2f} {one:12.2f} {two:12.2f} {cells['halves'][0]} {cells['procs'][0]}"
        print(f"{times_text} {loop / one:10.2f}× {one / two:8.2f}× {cells['halves'][1]} {cells['procs'][1]}")
    print(f"load average after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
