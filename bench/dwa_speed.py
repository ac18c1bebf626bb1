"""DWA planning step speed: CPU milliseconds per `decide`, the planners before issue 18's compiled ones
against the planner now, on the same inputs.

The inputs are real: every (scan, goal, velocity) `DWAPlanner.decide` receives while dwa and nav drive
the first `--scenarios` seeded `semantic` cases (moving humans and robots) for up to 15 simulated
seconds each (`tests/deploy/test_dwa_kernel.py`'s `record_situations`; that test proves the planners
decide the same on them). Three planners: `MatrixDwaPlanner` (numpy, the clearances as one matrix
product), `NumpyDwaPlanner` (numpy, the clearances compiled: issue 18's first step) and `DWAPlanner`
(the whole evaluation compiled). Each repeat times every situation once with each planner, after one
warm-up call (numba's compile or cache load). Times are CPU time of this process (`time.process_time`;
the matrix product's BLAS threads count too), the figure that matters on the CPU-bound evaluation
machine. The last line printed is one JSON object.

Run: `python bench/dwa_speed.py [--scenarios 4] [--repeats 3]` (figures on a shared machine are noisy).
"""

from __future__ import annotations

import argparse
import json
import time

from common.config import Config
from deploy.baselines.dwa import DWAPlanner
from tests.deploy.test_dwa_kernel import MatrixDwaPlanner, NumpyDwaPlanner, record_situations


def ms_per_step(planner: DWAPlanner, situations: list[tuple]) -> float:
    start = time.process_time()
    for ranges, angles, goal, velocity in situations:
        planner.decide(ranges, angles, goal, velocity)
    return (time.process_time() - start) / len(situations) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=4, help="seeded semantic scenarios to record (>= 1)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes over all situations (>= 1)")
    args = parser.parse_args()
    if args.scenarios < 1 or args.repeats < 1:
        parser.error("--scenarios and --repeats must be >= 1")
    config = Config()
    situations = record_situations(config, args.scenarios, 15.0)
    a = config.arena
    planners = {name: kind(config.dwa, a.robot_radius, a.range_max, a.laser_offset_x)
                for name, kind in (("matrix", MatrixDwaPlanner), ("numpy", NumpyDwaPlanner), ("compiled", DWAPlanner))}
    for planner in planners.values():
        planner.decide(*situations[0])
    result = {"situations": len(situations), **{f"{name}_ms": [] for name in planners}}
    for _ in range(args.repeats):
        for name, planner in planners.items():
            result[f"{name}_ms"].append(round(ms_per_step(planner, situations), 3))
        print("decide: " + ", ".join(f"{name} {result[f'{name}_ms'][-1]:.2f} ms" for name in planners))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
