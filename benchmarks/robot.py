"""Robot adapter benchmark: cost of one control tick and real-time factor of the simulation loop.

    python benchmarks/robot.py [--sides left,right]

Runs the in-process fetch demo (no Zenoh, no rendering) and prints JSON: ``tick_us_p50``,
``tick_us_p99`` (wall time of one control tick: safety, task, attractor + DLS, ruckig, MuJoCo
substeps), ``realtime_factor`` (simulated seconds per wall second of the whole loop, decisions
included; > 1 means faster than real time), the same on CPU time (``tick_cpu_us_*``,
``cpu_realtime_factor``: the loop's own cost, without preemption), and the fetch outcomes; it
exits non-zero unless every fetch is delivered.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np

from adapters.robot.demo import run_fetches
from adapters.robot.sim import RobotSim
from daemon.config import load_config


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sides", default="left,right")
    parser.add_argument("--config", default=None)
    args = parser.parse_args()
    cfg = load_config(args.config).robot
    sim = RobotSim(cfg)
    sides = args.sides.split(",")
    costs: list[int] = []
    cpu: list[int] = []
    orig_tick = sim.tick

    def timed_tick() -> None:
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        orig_tick()
        costs.append(time.perf_counter_ns() - t0)
        cpu.append(time.thread_time_ns() - c0)

    sim.tick = timed_tick  # measure the real tick inside the real loop
    wall0, cpu0 = time.perf_counter(), time.process_time()
    summary = run_fetches(sim, sides)
    wall, cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
    us = np.asarray(costs) / 1000.0
    cpu_us = np.asarray(cpu) / 1000.0
    print(
        json.dumps(
            {
                "tick_us_p50": round(float(np.percentile(us, 50)), 1),
                "tick_us_p99": round(float(np.percentile(us, 99)), 1),
                "tick_us_max": round(float(us.max()), 1),
                "realtime_factor": round(sim.t / wall, 2),
                # The same on CPU time: what the loop costs, without the preemption a shared
                # machine adds to the wall-clock figures.
                "tick_cpu_us_p50": round(float(np.percentile(cpu_us, 50)), 1),
                "tick_cpu_us_p99": round(float(np.percentile(cpu_us, 99)), 1),
                "cpu_realtime_factor": round(sim.t / cpu_s, 2),
                "ticks": len(costs),
                "control_hz": cfg.control_hz,
                "physics_substeps": sim.substeps,
                "sim_s": round(sim.t, 3),
                "wall_s": round(wall, 3),
                "fetches": [(f["side"], f["outcome"]) for f in summary["fetches"]],
                "machine": platform.machine(),
                "python": platform.python_version(),
            }
        )
    )
    # A run that delivered nothing measured a broken loop, not a tick: fail loudly.
    undelivered = [(f["side"], f["outcome"]) for f in summary["fetches"] if f["outcome"] != "delivered"]
    if not costs or len(summary["fetches"]) != len(sides) or undelivered:
        print(f"robot: {len(summary['fetches'])} of {len(sides)} fetches ran; not delivered: {undelivered}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
