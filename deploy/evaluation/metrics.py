"""Per-run metrics from a recorded trajectory, and per-planner aggregates with Wilson intervals.

A run is recorded as a `Trajectory`: one row per control step (time, robot pose, contact flag,
clearance to the nearest human and robot) plus the outcome. Definitions:

| metric                  | definition |
|-------------------------|------------|
| success                 | outcome == "goal" (reached within the time limit, still in the arena) |
| error                   | not success: timeout, left the arena, no path, planner failure |
| time_to_goal [s]        | t[-1] - t[0] of a successful run (NaN otherwise) |
| path_length [m]         | sum of the distances between consecutive recorded positions |
| obstacles_hit           | separate contacts: rising edges of the contact flag |
| min_human_clearance [m] | min over the run (centre distance minus both radii); NaN when no human |
| human_violation_steps   | steps with human clearance < rewards.human_safety_distance (0.7 m) |
| human_violation_events  | separate violations: rising edges of that condition |
| robot_* (0.2 m)         | the same for other robots |

Aggregates (`aggregate`): the paper's rows (mean distance and time over successful runs, error rate
k/n, obstacles hit per run) plus the success rate with a Wilson 95 % interval and the violation rates
(violation steps / all steps, violation events per run, share of runs with a violation).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from common.config import RewardConfig
from common.geometry import NO_DETECTION_DISTANCE
from common.stats import wilson_interval

OUTCOMES = ("goal", "timeout", "left_arena", "no_path", "failed")


@dataclass
class Trajectory:
    """One run, step by step. Clearances are NaN (or >= NO_DETECTION_DISTANCE, 10 m, "no detection")
    when there is no human / robot in the world."""

    t: np.ndarray  # (T,) [s] simulated time of each step
    xy: np.ndarray  # (T, 2) [m] robot positions (map frame, ground truth)
    contact: np.ndarray  # (T,) bool: robot touching an obstacle, wall or mover
    human_clearance: np.ndarray  # (T,) [m]
    robot_clearance: np.ndarray  # (T,) [m]
    outcome: str  # one of OUTCOMES
    theta: np.ndarray | None = None  # (T,) [rad] optional heading (for plots)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        n = len(self.t)
        self.xy = np.asarray(self.xy, dtype=np.float64).reshape(n, 2)
        self.contact = np.asarray(self.contact, dtype=bool).reshape(n)
        self.human_clearance = np.asarray(self.human_clearance, dtype=np.float64).reshape(n)
        self.robot_clearance = np.asarray(self.robot_clearance, dtype=np.float64).reshape(n)
        if self.outcome not in OUTCOMES:
            raise ValueError(f"unknown outcome {self.outcome!r}; allowed: {', '.join(OUTCOMES)}")


@dataclass
class RunMetrics:
    """The metrics of one run (one CSV row, with the run's identifiers added by the caller)."""

    success: bool
    outcome: str
    time_to_goal: float
    duration: float
    path_length: float
    obstacles_hit: int
    min_human_clearance: float
    min_robot_clearance: float
    human_violation_steps: int
    human_violation_events: int
    robot_violation_steps: int
    robot_violation_events: int
    steps: int

    def to_dict(self) -> dict:
        return asdict(self)


def rising_edges(flags: np.ndarray) -> int:
    """Number of separate True stretches (a stretch starting at step 0 counts)."""
    flags = np.asarray(flags, dtype=bool).reshape(-1)
    if not len(flags):
        return 0
    return int(flags[0]) + int(np.count_nonzero(flags[1:] & ~flags[:-1]))


def _present(clearance: np.ndarray, no_detection: float) -> np.ndarray:
    return np.isfinite(clearance) & (clearance < no_detection)


def run_metrics(traj: Trajectory, human_safety_distance: float = RewardConfig.human_safety_distance,
                robot_safety_distance: float = RewardConfig.robot_safety_distance,
                no_detection: float = NO_DETECTION_DISTANCE) -> RunMetrics:
    """The metrics of one recorded run (see the module table); the safety distances default to the
    reward config's."""
    n = len(traj.t)
    steps = np.diff(traj.xy, axis=0) if n > 1 else np.zeros((0, 2))
    length = float(np.hypot(steps[:, 0], steps[:, 1]).sum())
    duration = float(traj.t[-1] - traj.t[0]) if n else 0.0
    success = traj.outcome == "goal"
    values = {}
    for kind, clearance, limit in (("human", traj.human_clearance, human_safety_distance),
                                   ("robot", traj.robot_clearance, robot_safety_distance)):
        present = _present(clearance, no_detection)
        violating = present & (clearance < limit)
        values[f"min_{kind}_clearance"] = float(clearance[present].min()) if present.any() else math.nan
        values[f"{kind}_violation_steps"] = int(violating.sum())
        values[f"{kind}_violation_events"] = rising_edges(violating)
    return RunMetrics(
        success=success,
        outcome=traj.outcome,
        time_to_goal=duration if success else math.nan,
        duration=duration,
        path_length=length,
        obstacles_hit=rising_edges(traj.contact),
        steps=n,
        **values,
    )


def _mean_std(values: list[float]) -> tuple[float, float]:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    if not len(a):
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0


@dataclass
class PlannerSummary:
    """The aggregate of one planner's runs (one row of the comparison table)."""

    planner: str
    runs: int
    successes: int
    success_rate: float
    success_low: float  # Wilson 95 %
    success_high: float
    errors: int
    error_rate: float
    distance_mean: float  # [m] over successful runs (the paper's "distance")
    distance_std: float
    time_mean: float  # [s] over successful runs (the paper's "time")
    time_std: float
    obstacles_hit_mean: float  # per run
    obstacles_hit_total: int
    human_violation_step_rate: float  # violating steps / all steps
    human_violation_events_per_run: float
    human_violation_run_rate: float  # share of runs with at least one violation
    robot_violation_step_rate: float
    robot_violation_events_per_run: float
    robot_violation_run_rate: float
    outcomes: dict = field(default_factory=dict)  # outcome -> count

    def to_dict(self) -> dict:
        return asdict(self)


def aggregate(planner: str, runs: list[RunMetrics]) -> PlannerSummary:
    """Aggregate one planner's runs."""
    n = len(runs)
    k = sum(r.success for r in runs)
    low, high = wilson_interval(k, n)
    ok = [r for r in runs if r.success]
    d_mean, d_std = _mean_std([r.path_length for r in ok])
    t_mean, t_std = _mean_std([r.time_to_goal for r in ok])
    total_steps = max(1, sum(r.steps for r in runs))
    outcomes: dict[str, int] = {}
    for r in runs:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    per_run = 1.0 / n if n else math.nan
    return PlannerSummary(
        planner=planner,
        runs=n,
        successes=k,
        success_rate=k / n if n else math.nan,
        success_low=low,
        success_high=high,
        errors=n - k,
        error_rate=(n - k) / n if n else math.nan,
        distance_mean=d_mean,
        distance_std=d_std,
        time_mean=t_mean,
        time_std=t_std,
        obstacles_hit_mean=sum(r.obstacles_hit for r in runs) * per_run,
        obstacles_hit_total=sum(r.obstacles_hit for r in runs),
        human_violation_step_rate=sum(r.human_violation_steps for r in runs) / total_steps,
        human_violation_events_per_run=sum(r.human_violation_events for r in runs) * per_run,
        human_violation_run_rate=sum(r.human_violation_steps > 0 for r in runs) * per_run,
        robot_violation_step_rate=sum(r.robot_violation_steps for r in runs) / total_steps,
        robot_violation_events_per_run=sum(r.robot_violation_events for r in runs) * per_run,
        robot_violation_run_rate=sum(r.robot_violation_steps > 0 for r in runs) * per_run,
        outcomes=outcomes,
    )


def markdown_table(summaries: list[PlannerSummary]) -> str:
    """The comparison table, one column per planner as in the paper, plus the extra rows."""

    def fmt(mean: float, std: float, unit: str) -> str:
        return "n/a" if not math.isfinite(mean) else f"{mean:.2f} ± {std:.2f} {unit}"

    rows = [
        ("Distance (successful runs)", [fmt(s.distance_mean, s.distance_std, "m") for s in summaries]),
        ("Time (successful runs)", [fmt(s.time_mean, s.time_std, "s") for s in summaries]),
        ("Error rate", [f"{100 * s.error_rate:.2f} % ({s.errors}/{s.runs})" for s in summaries]),
        ("Obstacles hit", [f"{s.obstacles_hit_total} ({s.obstacles_hit_mean:.2f}/run)" for s in summaries]),
        ("Success rate [Wilson 95 %]",
         [f"{100 * s.success_rate:.1f} % [{100 * s.success_low:.1f}, {100 * s.success_high:.1f}]" for s in summaries]),
        ("Human < 0.7 m: steps / events per run",
         [f"{100 * s.human_violation_step_rate:.2f} % / {s.human_violation_events_per_run:.2f}" for s in summaries]),
        ("Robot < 0.2 m: steps / events per run",
         [f"{100 * s.robot_violation_step_rate:.2f} % / {s.robot_violation_events_per_run:.2f}" for s in summaries]),
        ("Outcomes", [", ".join(f"{k} {v}" for k, v in sorted(s.outcomes.items())) for s in summaries]),
    ]
    header = "| | " + " | ".join(s.planner for s in summaries) + " |"
    sep = "|---|" + "---|" * len(summaries)
    lines = [header, sep] + [f"| {name} | " + " | ".join(cells) + " |" for name, cells in rows]
    return "\n".join(lines) + "\n"
