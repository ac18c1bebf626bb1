"""Training progress: aggregates what actors, replay and the learner report, logs it, prints it.

Inputs (all fed from the learner's main thread, so no locks):
  - episode results from the actors (`add_episode`): success rate and mean return over the last
    `window` episodes (the paper's mean success bound is checked on this window);
  - actor stats (`add_actor_stats`): total env steps, env steps/s, the weights version each acts with;
  - replay stats (`add_replay_stats`): size, insert and sample rates, and with `prioritized` the
    priority updates the replay applied and dropped as stale;
  - learner updates (`add_update`): loss, mean Q; and the batches the DQN skipped (`add_skipped_batch`).

Episodes, actor and replay stats are believed only within what the run can produce
(learner/reports.py); a report beyond is refused, counted by reason (`refused_reports` in
metrics.jsonl) and logged.

Outputs in the run folder: `episodes.jsonl` (one line per episode) and `metrics.jsonl` (one line
per report window, ~2 s; each names the network's `dueling` heads, so a curve says what learned),
plus a one-line plain-text display printed every report (works in a non-tty log file). Every line
is strict JSON (`json_line`: a non-finite number is written as null).
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from common.config import Config
from learner.reports import ReportBounds, ReportRefused

log = logging.getLogger("learner")


def json_line(record: dict) -> str:
    """One strict JSON line (RFC 8259, which has no NaN or infinity): non-finite floats become null."""
    def finite(value: Any) -> Any:
        if isinstance(value, float):
            return value if math.isfinite(value) else None
        if isinstance(value, dict):
            return {k: finite(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [finite(v) for v in value]
        return value

    return json.dumps(finite(record), allow_nan=False) + "\n"


@dataclass
class ActorView:
    env_steps: int = 0  # the actor's own count in its last believed report
    counted: int = 0  # the env steps of it the run counts (across the actor's restarts)
    steps_per_s: float = 0.0
    weights_version: int = -1
    seen_at: float = 0.0


@dataclass
class Progress:
    """Aggregates and logs progress; see the module docstring."""

    run_dir: Path | None = None
    window: int = 100
    report_every_s: float = 2.0
    out: TextIO | None = field(default=None)
    dueling: bool = False  # network.dueling, recorded in every metrics line
    prioritized: bool = False  # replay.prioritized: the replay's priority counters are recorded
    # aggregates
    episodes: int = 0
    recent_success: deque = field(default_factory=deque)
    recent_return: deque = field(default_factory=deque)
    actors: dict[str, ActorView] = field(default_factory=dict)
    replay: dict[str, Any] = field(default_factory=dict)
    updates: int = 0
    skipped_batches: int = 0  # batches the DQN skipped for a non-finite loss or gradient
    env_steps_offset: int = 0  # env steps before a --resume
    bounds: ReportBounds = field(default_factory=lambda: ReportBounds.for_config(Config()))
    refused: Counter = field(default_factory=Counter)  # reports refused, by reason
    _replay_stats: Any = None  # the last believed `wire.ReplayStats`
    _window_updates: int = 0
    _loss_sum: float = 0.0
    _q_sum: float = 0.0
    _last_report: float = field(default_factory=time.monotonic)
    _start: float = field(default_factory=time.monotonic)
    elapsed_offset_s: float = 0.0  # wall time of the run before a --resume
    _episodes_file: TextIO | None = None
    _metrics_file: TextIO | None = None

    def __post_init__(self) -> None:
        self.recent_success = deque(self.recent_success, maxlen=self.window)
        self.recent_return = deque(self.recent_return, maxlen=self.window)
        if self.run_dir is not None:
            self.run_dir = Path(self.run_dir)
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self._episodes_file = open(self.run_dir / "episodes.jsonl", "a", buffering=1)
            self._metrics_file = open(self.run_dir / "metrics.jsonl", "a", buffering=1)

    # ---- inputs ---------------------------------------------------------------------------
    def add_episode(self, result: Any, latest_version: int, stage: str = "", in_window: bool = True) -> None:
        """One `common.wire.EpisodeResult`, believed within `bounds` (the learner has published weights up
        to `latest_version`); `in_window=False` logs and counts it but leaves it out of the success
        window (an episode of the run's previous phase)."""
        try:
            self.bounds.check_episode(result, latest_version)
        except ReportRefused as e:
            self.refuse("episode", e)
            return
        self.episodes += 1
        if in_window:
            self.recent_success.append(1.0 if result.success else 0.0)
            self.recent_return.append(float(result.episode_return))
        if self._episodes_file is not None:
            record = {
                "episode": self.episodes,
                "time_s": round(self.elapsed_s, 3),
                "env_steps": self.env_steps,
                "updates": self.updates,
                "actor": result.actor,
                "env": result.env,
                "return": float(result.episode_return),
                "length": int(result.length),
                "success": bool(result.success),
                "collisions": int(result.collisions),
                "timeout": bool(result.timeout),
                "human_violations": int(result.human_violations),
                "robot_violations": int(result.robot_violations),
                "weights_version": int(result.weights_version),
                "stage": result.stage or stage,
                "phase": int(result.phase),
            }
            self._episodes_file.write(json_line(record))

    def add_actor_stats(self, stats: Any, latest_version: int) -> None:
        """One `common.wire.ActorStats` (the latest per actor wins), believed within `bounds` (the learner
        has published weights up to `latest_version`); its new env steps count, a restart's too."""
        now = time.monotonic()
        previous = self.actors.get(stats.actor)
        counted = previous.counted if previous is not None else 0
        try:
            if previous is None:
                self.bounds.new_actor(len(self.actors))
            added = self.bounds.actor_steps(stats, previous.env_steps if previous else None, counted,
                                            now - self._start, latest_version)
        except ReportRefused as e:
            self.refuse("actor_stats", e)
            return
        self.actors[stats.actor] = ActorView(
            env_steps=int(stats.env_steps),
            counted=counted + added,
            steps_per_s=float(stats.steps_per_s),
            weights_version=int(stats.weights_version),
            seen_at=now,
        )

    def add_replay_stats(self, stats: Any) -> None:
        """One `common.wire.ReplayStats`, believed within `bounds`."""
        try:
            self.bounds.check_replay(stats, self._replay_stats)
        except ReportRefused as e:
            self.refuse("replay_stats", e)
            return
        self._replay_stats = stats
        self.replay = {
            "size": int(stats.size),
            "inserted": int(stats.inserted),
            "sampled": int(stats.sampled),
            "insert_rate": float(stats.insert_rate),
            "sample_rate": float(stats.sample_rate),
            "capacity": int(stats.capacity),
            "holds": int(stats.holds),  # acks that held an actor back (replay.limit_inserts)
        }
        if self.prioritized:
            self.replay["priorities_applied"] = int(stats.priorities_applied)
            self.replay["priorities_stale"] = int(stats.priorities_stale)

    def refuse(self, what: str, error: ReportRefused) -> None:
        """Count and log a refused report (the first ten, then every thousandth)."""
        self.refused[f"{what}/{error.reason}"] += 1
        n = sum(self.refused.values())
        if n <= 10 or n % 1000 == 0:
            log.warning("refused %s (%s), %d refused so far", what, error, n)

    def add_skipped_batch(self) -> None:
        self.skipped_batches += 1

    def add_update(self, metrics: dict[str, float]) -> None:
        self.updates += 1
        self._window_updates += 1
        self._loss_sum += metrics.get("losses/td_loss", 0.0)
        self._q_sum += metrics.get("losses/mean_q", 0.0)

    def reset_window(self) -> None:
        """Start the success window afresh (a new phase of the run)."""
        self.recent_success.clear()
        self.recent_return.clear()

    # ---- aggregates ------------------------------------------------------------------------
    @property
    def elapsed_s(self) -> float:
        return self.elapsed_offset_s + time.monotonic() - self._start

    @property
    def env_steps(self) -> int:
        return self.env_steps_offset + sum(a.counted for a in self.actors.values())

    @property
    def env_steps_per_s(self) -> float:
        stale = time.monotonic() - 5.0
        return sum(a.steps_per_s for a in self.actors.values() if a.seen_at >= stale)

    @property
    def success_rate(self) -> float:
        return sum(self.recent_success) / len(self.recent_success) if self.recent_success else 0.0

    @property
    def mean_return(self) -> float:
        return sum(self.recent_return) / len(self.recent_return) if self.recent_return else math.nan

    def window_full(self) -> bool:
        return len(self.recent_success) >= self.window

    def version_lag(self, latest_version: int) -> int | None:
        """Latest broadcast version minus the oldest version an actor acts with."""
        versions = [a.weights_version for a in self.actors.values() if a.weights_version >= 0]
        return latest_version - min(versions) if versions else None

    # ---- outputs ---------------------------------------------------------------------------
    def maybe_report(self, *, epsilon: float, weights_version: int, stage: str, force: bool = False) -> dict | None:
        """Every `report_every_s`: one metrics.jsonl record and one printed line. Returns the record."""
        now = time.monotonic()
        dt = now - self._last_report
        if not force and dt < self.report_every_s:
            return None
        n = self._window_updates
        record = {
            "time_s": round(self.elapsed_s, 3),
            "stage": stage,
            "dueling": self.dueling,
            "updates": self.updates,
            "updates_per_s": round(n / dt, 2) if dt > 0 else 0.0,
            "loss": self._loss_sum / n if n else None,
            "mean_q": self._q_sum / n if n else None,
            "env_steps": self.env_steps,
            "env_steps_per_s": round(self.env_steps_per_s, 1),
            "episodes": self.episodes,
            "success_rate": round(self.success_rate, 4),
            "mean_return": None if math.isnan(self.mean_return) else round(self.mean_return, 3),
            "epsilon": round(epsilon, 4),
            "weights_version": weights_version,
            "actor_versions": {k: v.weights_version for k, v in sorted(self.actors.items())},
            "version_lag": self.version_lag(weights_version),
            "replay": dict(self.replay),
            "skipped_batches": self.skipped_batches,
            "refused_reports": dict(sorted(self.refused.items())),
        }
        if self._metrics_file is not None:
            self._metrics_file.write(json_line(record))
        print(format_line(record), file=self.out or sys.stdout, flush=True)
        self._last_report = now
        self._window_updates = 0
        self._loss_sum = 0.0
        self._q_sum = 0.0
        return record

    def state_dict(self) -> dict:
        return {
            "episodes": self.episodes,
            "recent_success": list(self.recent_success),
            "recent_return": list(self.recent_return),
            "updates": self.updates,
            "env_steps": self.env_steps,
            "elapsed_s": self.elapsed_s,
        }

    def load_state_dict(self, state: dict) -> None:
        self.episodes = int(state["episodes"])
        self.recent_success.extend(float(x) for x in state["recent_success"])
        self.recent_return.extend(float(x) for x in state["recent_return"])
        self.updates = int(state["updates"])
        self.env_steps_offset = int(state["env_steps"])
        self.elapsed_offset_s = float(state["elapsed_s"])

    def close(self) -> None:
        for f in (self._episodes_file, self._metrics_file):
            if f is not None:
                f.close()
        self._episodes_file = self._metrics_file = None


def format_line(r: dict) -> str:
    """The live one-line display."""
    loss = f"{r['loss']:.3f}" if r["loss"] is not None else "-"
    mean_q = f"{r['mean_q']:.2f}" if r["mean_q"] is not None else "-"
    ret = f"{r['mean_return']:.1f}" if r["mean_return"] is not None else "-"
    lag = r["version_lag"] if r["version_lag"] is not None else "-"
    replay = r["replay"]
    replay_text = f"{replay['size']}" if replay else "?"
    minutes = r["time_s"] / 60.0
    return (
        f"[{minutes:6.1f} min {r['stage']}] env {r['env_steps']} ({r['env_steps_per_s']:.0f}/s) | "
        f"upd {r['updates']} ({r['updates_per_s']:.0f}/s) loss {loss} q {mean_q} | "
        f"ep {r['episodes']} succ {r['success_rate']:.2f} ret {ret} | eps {r['epsilon']:.3f} | "
        f"replay {replay_text} | w v{r['weights_version']} lag {lag}"
    )


def read_jsonl(path: Path) -> list[dict]:
    """The records of a run's JSON-lines file (metrics.jsonl, greedy.jsonl, ...); none if it is missing.
    A line that does not parse (cut short by a killed run, or being written now) is left out."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows
