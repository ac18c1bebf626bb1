"""The evaluation's bridge mode: runs through `python -m deploy.bridge` and planner processes over zenoh.

One runner is one bridge process and, per planner, one planner process (`python -m deploy.planner
--kind dwa|nav` or `python -m deploy.agent --model PATH`) that stays up for all its runs, on a loopback
endpoint of their own; started and stopped by `common.processes` (Ctrl-C with 10 s of grace, then
SIGKILL). `evaluation.workers` runners share the cases (`deploy.evaluation.workers`). Every process
it starts keeps simulated time (`--use-sim-time`), published by the bridge: lock-stepped by default
(`evaluation.lockstep`: the bridge steps on from each control instant once the planner's command for
it has come, `deploy.bridge.lockstep`) and paced at `evaluation.time_factor` at most (0: unpaced). Each run:
`sim/reset` with the scenario, then the bridge's `sim/state` (the truth, 10 Hz) is recorded until the
goal is reached, `evaluation.time_limit_s` of simulated time pass, the robot leaves the arena, or the
planner reports "no path" on `planner/status`. Its `movers` give the trajectory's people.

The bridge counts late commands (`late_commands`: received a control period or more after their
instant) and, lock-stepped, the instants it stepped on without a command (`lockstep_timeouts`);
`clock_counts` holds both per planner, from its first command to its last run's end. A planner that
falls behind makes its runs a different experiment (the robot drives on older commands), so a
figure with late commands is not valid.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from common.config import Config
from common.geometry import NO_DETECTION_DISTANCE
from common.processes import start_child, stop_children
from deploy.baselines.controllers import CLASSIC_KINDS
from deploy.control.planner import status_key
from deploy.evaluation.direct import out_of_arena
from deploy.evaluation.protocol import EvalCase
from deploy.evaluation.report import planner_label
from deploy.evaluation.trajectory import Trajectory, contact_code, people_from_movers
from deploy.ros import messages as ros

log = logging.getLogger("deploy.evaluate")
REPO = Path(__file__).resolve().parents[2]
CLOCK_COUNTS = ("late_commands", "lockstep_timeouts")  # sim/state counters that say whether a run kept up
STATE_INBOX = 100_000  # sim/state samples kept for the runner (10 Hz: hours of them)
WAKE_S = 0.05  # [s] a waiting runner looks at its stop event and the bridge process this often
LOCKSTEP_PERIOD_WALL_S = 0.5  # [s] a lock-stepped run's wall deadline allows this much per control period


class Stopped(Exception):
    """The runner's `stop` event was set (another worker failed, or the evaluation was interrupted)."""


def _spawn(args: list[str], log_path: Path) -> subprocess.Popen:
    """`python ARGS` from the repository root (this checkout's packages first), logging to `log_path`."""
    log_file = open(log_path, "w")  # noqa: SIM115 - the child owns it until it exits (closed by _finish)
    env = {"PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = start_child([sys.executable, *args], log_file, env=env, cwd=REPO)
    proc.log_file = log_file
    return proc


def _finish(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """Ctrl-C (SIGINT) and `timeout` seconds of grace, then SIGKILL; returns the exit code."""
    stop_children([proc], [(signal.SIGINT, timeout)])
    proc.log_file.close()
    return proc.returncode


def check_clock(config: Config) -> None:
    """Raise ValueError unless the evaluation's clock is one the planners can keep up with."""
    e = config.evaluation
    if not e.lockstep and e.time_factor == 0:
        raise ValueError("evaluation.time_factor 0 (unpaced) needs evaluation.lockstep=true: an unpaced clock "
                         "that does not wait for the planners leaves them all behind; give a factor (e.g. 4)")


def clock_args(config: Config) -> list[str]:
    """The bridge's clock flags: paced at evaluation.time_factor (0: unpaced), lock-stepped or not."""
    e = config.evaluation
    return ["--time-factor", str(e.time_factor), *(["--set", "bridge.lockstep=true"] if e.lockstep else [])]


def clock_text(config: Config) -> str:
    e = config.evaluation
    if not e.lockstep:
        return f"time factor {e.time_factor:g}"
    return "lock-step clock" + (f" at time factor {e.time_factor:g} at most" if e.time_factor else "")


class BridgeRunner:
    """Runs through `python -m deploy.bridge` and planner processes over zenoh on loopback.

    Args:
        tag: added to the log files' names (bridge<tag>.log, planner_<name><tag>.log), one per worker.
        stop: set to make every wait of this runner raise `Stopped` (shared by the workers).
    """

    def __init__(self, config: Config, out_dir: Path, overrides: list[str],
                 robot_namespace: str = "eval", bridge_args: list[str] | None = None, view=None, tag: str = "",
                 stop: threading.Event | None = None):
        import zenoh

        from deploy.ros import messages as ros

        self.zenoh = zenoh
        self.config = config
        self.out_dir = out_dir
        self.tag = tag
        self.stop = stop if stop is not None else threading.Event()
        self.overrides = overrides
        self.ns = robot_namespace
        self.topics = ros.topics(robot_namespace)
        common = [a for o in overrides for a in ("--set", o)]
        self.common_args = [*common, "--use-sim-time"]  # every process on the bridge's simulated clock
        self.view = view  # a common.view.ViewSession: the bridge logs its world into it, we add run events
        self.spans: list[tuple[str, str, int, int]] = []  # (planner, case_id, reset time, last state time) [ns]
        self.clock_counts: dict[str, dict[str, int]] = {}  # planner -> CLOCK_COUNTS over its runs
        self._last_state: dict = {}
        self.states_dropped = 0  # sim/state samples that found the inbox full
        extra = list(bridge_args or [])
        if view is not None and view.url:
            extra += ["--view-connect", view.url, "--view-recording-id", view.recording_id]
        self.bridge_log = out_dir / f"bridge{tag}.log"
        self._bridge_args = ["--namespace", self.ns, "--noise", config.arena.noise, "--stage", "semantic",
                             "--progress-every", "30", *self.common_args, *clock_args(config), *extra]
        self._start_bridge()

    def _start_bridge(self) -> None:
        """The bridge on a port that was free a moment ago, and our session to it."""
        from common.transport import free_loopback_endpoint, open_session

        self.endpoint = free_loopback_endpoint()
        self.bridge = _spawn(["-m", "deploy.bridge", "--listen", self.endpoint, *self._bridge_args], self.bridge_log)
        zcfg = dataclasses.replace(self.config.zenoh, connect=[self.endpoint], listen=["tcp/127.0.0.1:0"])
        self.session = open_session(zcfg)
        # sim/state wakes the waiting worker when it comes (no polling: the runner waits most of its time)
        self._states: queue.Queue[bytes] = queue.Queue(STATE_INBOX)
        self.states = self.session.declare_subscriber(self.topics.sim_state, self._on_state)
        self.statuses = self.session.declare_subscriber(status_key(self.ns), self.zenoh.handlers.FifoChannel(10_000))

    def _on_state(self, sample) -> None:
        try:
            self._states.put_nowait(sample.payload.to_bytes())
        except queue.Full:  # nobody reads (between planners); the run that follows starts with a reset
            self.states_dropped += 1
            if self.states_dropped == 1 or self.states_dropped % 10_000 == 0:
                log.warning("sim/state inbox full: %d samples dropped (no run was reading them)", self.states_dropped)

    def wait_ready(self, attempts: int = 3) -> None:
        """Until the bridge publishes its first sim/state (started in __init__, so several start at once).
        A bridge whose port was taken between our pick and its bind (another process on the machine) is
        started again on a new port, up to `attempts` times in all."""
        for attempt in range(1, attempts + 1):
            try:
                if self._next_state(30.0) is None:
                    raise RuntimeError(f"the bridge published no sim/state within 30 s (see {self.bridge_log})")
                return
            except RuntimeError:
                taken = self.bridge.poll() is not None and "Address already in use" in self._bridge_log_text()
                if not taken or attempt == attempts:
                    raise
                log.warning("the bridge's port %s was taken before it bound it; starting it on another",
                            self.endpoint)
                self.close()
                self._start_bridge()

    def _bridge_log_text(self) -> str:
        try:
            return self.bridge_log.read_text(errors="replace")
        except OSError:
            return ""

    def _next_state(self, timeout_s: float) -> dict | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.stop.is_set():
                raise Stopped()
            if self.bridge.poll() is not None:
                raise RuntimeError(f"the bridge exited with {self.bridge.returncode} (see {self.bridge_log})")
            try:
                payload = self._states.get(timeout=min(WAKE_S, max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                continue
            try:
                self._last_state = ros.decode_json(payload)
            except ros.RosDecodeError:
                continue
            return self._last_state
        return None

    def _drain_statuses(self) -> list[dict]:
        out = []
        while (sample := self.statuses.try_recv()) is not None:
            try:
                out.append(json.loads(sample.payload.to_bytes()))
            except ValueError:
                pass
        return out

    def _reset(self, case: EvalCase) -> tuple[int, int]:
        """Load the case's world; returns (episode number, simulated time of the reset [ns])."""
        payload = json.dumps({"scenario": case.scenario.to_dict()})
        for _ in range(3):
            for reply in self.session.get(self.topics.sim_reset, payload=payload, timeout=10.0):
                if reply.ok is not None:
                    body = json.loads(reply.ok.payload.to_bytes())
                    return int(body["episode"]), int(body["time_ns"])
                log.warning("sim/reset refused: %s", reply.err.payload.to_bytes().decode(errors="replace"))
            time.sleep(0.5)
        raise RuntimeError("the bridge did not answer sim/reset")

    def _start_planner(self, planner: str) -> subprocess.Popen:
        common = ["--connect", self.endpoint, "--namespace", self.ns, *self.common_args, "--log-level", "WARNING"]
        safe = "".join(ch if ch.isalnum() else "_" for ch in planner)[-60:]
        log_path = self.out_dir / f"planner_{safe}{self.tag}.log"
        if planner in CLASSIC_KINDS:
            return _spawn(["-m", "deploy.planner", "--kind", planner, *common], log_path)
        # no --stage: the agent packs the layout its model file names
        return _spawn(["-m", "deploy.agent", "--model", planner, "--goal-tolerance", "0", *common], log_path)

    def _wait_driving(self, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
        """Until the planner process sends commands (model loaded, loop running)."""
        deadline = time.monotonic() + timeout_s
        first = None
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"planner process exited with {proc.returncode} before driving")
            state = self._next_state(1.0)
            if state is None:
                continue
            n = int(state.get("commands", 0))
            if first is None:
                first = n
            elif n > first:
                return
        raise RuntimeError("planner process sent no cmd_vel within its start-up time")

    def run_planner(self, planner: str, cases: list[EvalCase], progress) -> list[Trajectory]:
        proc = self._start_planner(planner)
        try:
            self._wait_driving(proc)
            before = {k: int(self._last_state.get(k, 0)) for k in CLOCK_COUNTS}
            out = []
            for i, case in enumerate(cases):
                if proc.poll() is not None:
                    raise RuntimeError(f"planner {planner} exited with {proc.returncode} (see its log)")
                traj = self._run_case(planner, case, proc)
                out.append(traj)
                progress(planner, i, case, traj)
                self._log_run(planner, case, traj)
            self.clock_counts[planner] = {k: int(self._last_state.get(k, 0)) - before[k] for k in CLOCK_COUNTS}
            return out
        finally:
            _finish(proc)

    def _log_run(self, planner: str, case: EvalCase, traj: Trajectory) -> None:
        if self.view is None:
            return
        import rerun as rr

        self.view.recording.log("arena/events", rr.TextLog(f"{planner_label(planner)} {case.case_id}: {traj.outcome}"))

    def _run_case(self, planner: str, case: EvalCase, proc: subprocess.Popen) -> Trajectory:
        limit = self.config.evaluation.time_limit_s
        episode, reset_ns = self._reset(case)
        e = self.config.evaluation
        # lock-stepped: a planner far slower than any measured; paced: 3x the run's wall time
        wall_s = (limit / self.config.arena.dt * LOCKSTEP_PERIOD_WALL_S if e.lockstep
                  else limit / e.time_factor * 3.0)
        wall_deadline = time.monotonic() + wall_s + 30.0
        rows = []
        outcome = "failed"
        while time.monotonic() < wall_deadline:
            if proc.poll() is not None:  # lock-stepped, the clock would wait for it at every instant
                raise RuntimeError(f"planner {planner} exited with {proc.returncode} during {case.case_id} "
                                   f"(see its log)")
            if any(s.get("episode") == episode and s.get("status") == "no path" for s in self._drain_statuses()):
                outcome = "no_path"
                break
            state = self._next_state(1.0)
            if state is None or int(state.get("episode", -1)) != episode:
                continue
            rows.append(state)
            if state.get("goal_reached"):
                outcome = "goal"
                break
            if out_of_arena(state["pose"][:2], case.scenario.size):
                outcome = "left_arena"
                break
            if float(state["episode_time_s"]) >= limit:
                outcome = "timeout"
                break
        self.spans.append((planner, case.case_id, reset_ns, int(rows[-1]["time_ns"]) if rows else reset_ns))
        if not rows:
            rows = [{"episode_time_s": 0.0, "pose": list(case.scenario.robot_pose), "contact": "none",
                     "robot_clearance": NO_DETECTION_DISTANCE,
                     "movers": [{"class": m.kind, "radius": m.radius, "position": list(m.position),
                                 "velocity": [0.0, 0.0]} for m in case.scenario.movers]}]
        people = [people_from_movers(r["movers"]) for r in rows]
        return Trajectory(
            t=[float(r["episode_time_s"]) for r in rows], xy=[r["pose"][:2] for r in rows],
            theta=[float(r["pose"][2]) for r in rows], contact=[contact_code(r["contact"]) for r in rows],
            robot_clearance=[float(r["robot_clearance"]) for r in rows],
            people_xy=[p[0] for p in people], people_v=[p[1] for p in people], people_radius=people[0][2],
            robot_radius=self.config.arena.robot_radius, goal=case.scenario.goal, outcome=outcome)

    def close(self) -> None:
        from common.transport import close_session, undeclare

        undeclare(self.states, self.statuses)
        close_session(self.session)
        _finish(self.bridge)
