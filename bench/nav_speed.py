"""nav planning step speed: CPU milliseconds per `NavStack.step` and per replan, the numpy stack before
issue 18's compiled planners against the stack now, on the same inputs.

The inputs are real: every step's (pose, velocity, scan, time, goal) while nav drives the first
`--scenarios` seeded `crowd` cases for up to 20 simulated seconds each (`tests/deploy/test_nav_kernel.py`'s
`record_runs`; that test proves both stacks step the same on them), and every replan's map, laser hits,
start and goal (`tests/deploy/test_global_planner.py`'s `record_replans`). Before is `ReferenceNavStack`
(pure-Python A*, numpy marking, numpy DWA and following), after is `NavStack`. Each repeat replays every
run once with each stack (built beforehand: the map is made once per run, not per step), after one
warm-up pass (numba's cache load); and plans every replan once with each planner (marking the hits, then
A* and pruning). Times are CPU time of this process (`time.process_time`), the figure that matters on
the CPU-bound evaluation machine. The last line printed is one JSON object.

Run: `python bench/nav_speed.py [--scenarios 4] [--repeats 3]` (figures on a shared machine are noisy).
"""

from __future__ import annotations

import argparse
import json
import time

from common.config import Config
from deploy.baselines.nav import NavStack
from tests.deploy.test_global_planner import ReferencePlanner, record_replans
from tests.deploy.test_nav_kernel import ReferenceNavStack, record_runs, replay


def ms_per_step(stacks: list[NavStack], runs: list[tuple]) -> float:
    steps = sum(len(run_steps) for _, run_steps in runs)
    start = time.process_time()
    for stack, (_, run_steps) in zip(stacks, runs, strict=True):
        replay(stack, run_steps)
    return (time.process_time() - start) / steps * 1e3


def ms_per_replan(replans: list[tuple], radius: float) -> float:
    start = time.process_time()
    for grid, map_points, start_xy, goal in replans:
        grid.with_points(map_points, radius).plan(start_xy, goal)
    return (time.process_time() - start) / len(replans) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=4, help="seeded crowd scenarios to record (>= 1)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes over all runs (>= 1)")
    args = parser.parse_args()
    if args.scenarios < 1 or args.repeats < 1:
        parser.error("--scenarios and --repeats must be >= 1")
    config = Config()
    runs = record_runs(config, ["crowd"], args.scenarios, 20.0)
    asked = record_replans(config, ["crowd"], args.scenarios, 20.0)
    radius = config.nav.laser_obstacle_radius
    replans = {
        "after": asked,
        "before": [(ReferencePlanner(m.distance, m.origin, m.resolution, m.robot_radius, m.inflation,
                                     m.inflation_cost), points, s, g) for m, points, s, g in asked],
    }
    stacks = {"before": ReferenceNavStack, "after": NavStack}
    result = {"runs": len(runs), "steps": sum(len(s) for _, s in runs), "replans": len(asked)}
    for name in ("before", "after"):
        result[f"step_{name}_ms"] = []
        result[f"replan_{name}_ms"] = []
        ms_per_step([stacks[name].from_scenario(config, scenario) for scenario, _ in runs], runs)  # warm-up
        ms_per_replan(replans[name][:1], radius)
    for _ in range(args.repeats):
        for name in ("before", "after"):
            built = [stacks[name].from_scenario(config, scenario) for scenario, _ in runs]
            result[f"step_{name}_ms"].append(round(ms_per_step(built, runs), 3))
            result[f"replan_{name}_ms"].append(round(ms_per_replan(replans[name], radius), 3))
        print(f"step: before {result['step_before_ms'][-1]:.2f} ms, after {result['step_after_ms'][-1]:.2f} ms; "
              f"replan: before {result['replan_before_ms'][-1]:.2f} ms, after {result['replan_after_ms'][-1]:.2f} ms")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
