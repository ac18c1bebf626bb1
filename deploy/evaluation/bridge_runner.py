"""`python -m deploy.evaluate`: the comparison table of classic planners and trained models.

    python -m deploy.evaluate --planners nav dwa models/semantic.pt [--protocol paper|seeded]
                              [--stage static dynamic semantic] [--scenarios N] [--noise LEVEL]
                              [--time-factor F] [--direct] [--out DIR] [--set section.field=value ...]
                              [--view | --save FILE.rrd | --web] [--record DIR]

Every planner faces the same list of scenarios (`deploy.evaluation.protocol`, built once from
`evaluation.seed`). Runs go through the deploy bridge over zenoh by default: one bridge process
(`python -m deploy.bridge`) and, per planner, one planner process - `python -m deploy.planner --kind
dwa|nav` or `python -m deploy.agent --model PATH` - that stays up for all its runs. Each run:
`sim/reset` with the scenario, then the bridge's `sim/state` (the truth, 10 Hz) is recorded until the
goal is reached, `evaluation.time_limit_s` of simulated time pass, the robot leaves the arena, or the
planner reports "no path" on `planner/status`. The bridge's clock runs at `--time-factor` simulated
seconds per wall second (the bridge's pacing has no lock-step mode: 0 would leave every follower
behind, so pick the fastest factor the planners keep up with; the bridge counts late commands).

`--direct` is the fallback without zenoh: the same controllers drive an in-process ArenaWorld with the
bridge's drive limits, odometry drift and laser noise (`deploy.control.planner.run_direct`); models then see
the world's true nearest human/robot rather than the camera's detections. Results say which mode made
them.

Output in `--out` (default runs/eval-<timestamp>): `results.md` (the table, the command, the mode),
`runs.csv` (every run), `summary.json`, `trajectories.json`, `paths_<case>.png` (path overlays per
scenario), `box_time.png`, `box_distance.png`. Progress goes to stderr, one line per run.

Bridge mode only: `--view` (`--save FILE.rrd`, `--web`) shows the evaluated worlds in Rerun - the
bridge logs its world into the evaluator's viewer (`--view-connect`, rate-limited by
`view.max_rate_hz`), the evaluator adds one event per run; `--record DIR` has the bridge record
every topic it carries plus the true world (`deploy.bridge --record`), split afterwards into one MCAP
per run, `DIR/<planner>/<case_id>.mcap` (each from the run's sim/reset to its last sim/state).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from common.cli import EXIT_CONFIG_ERROR, add_common_arguments, config_from_args
from common.config import NOISE_LEVELS, STAGES, Config
from common.view import ViewError, add_view_arguments, view_from_args, view_requested
from deploy.control.planner import CLASSIC_KINDS, make_controller, out_of_arena, run_direct, status_key
from deploy.evaluation.metrics import Trajectory, aggregate, markdown_table, run_metrics
from deploy.evaluation.protocol import PROTOCOLS, EvalCase, build_cases

log = logging.getLogger("deploy.evaluate")
REPO = Path(__file__).resolve().parents[2]
BRIDGE_RECORDING = "bridge.mcap"  # in --record DIR while the evaluation runs; split into one file per run


# ---- running ---------------------------------------------------------------------------------------
class DirectRunner:
    """In-process runs (no zenoh)."""

    mode = "direct (in-process ArenaWorld, no zenoh)"

    def __init__(self, config: Config):
        self.config = config

    def run_planner(self, planner: str, cases: list[EvalCase], progress) -> list[Trajectory]:
        out = []
        for i, case in enumerate(cases):
            traj = run_direct(make_controller(planner, self.config), case.scenario, self.config, case.case_id)
            out.append(traj)
            progress(planner, i, case, traj)
        return out

    def close(self) -> None:
        pass


def _spawn(args: list[str], log_path: Path) -> subprocess.Popen:
    f = open(log_path, "w")  # noqa: SIM115 - the child owns it until it exits
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, stdout=f, stderr=subprocess.STDOUT)
    proc.log_file = f
    return proc


def _finish(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    proc.log_file.close()
    return proc.returncode


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def model_stage(path: str) -> str:
    """The stage whose layout a model has (semantic inputs or not), for `deploy.agent --stage`."""
    from common.network import load_model

    _, meta = load_model(path)
    return "semantic" if meta.get("layout", {}).get("semantic") else "static"


class BridgeRunner:
    """Runs through `python -m deploy.bridge` and planner processes over zenoh on loopback."""

    def __init__(self, config: Config, out_dir: Path, time_factor: float, overrides: list[str],
                 robot_namespace: str = "eval", bridge_args: list[str] | None = None, view=None):
        import zenoh

        from common.transport import free_loopback_endpoint, open_session
        from deploy.ros import messages as ros

        self.zenoh = zenoh
        self.config = config
        self.out_dir = out_dir
        self.time_factor = time_factor
        self.overrides = overrides
        self.ns = robot_namespace
        self.topics = ros.topics(robot_namespace)
        self.mode = f"bridge (zenoh, deploy.bridge at time factor {time_factor:g}, odometry localization)"
        self.endpoint = free_loopback_endpoint()
        common = [a for o in overrides for a in ("--set", o)]
        self.common_args = common
        self.view = view  # a common.view.ViewSession: the bridge logs its world into it, we add run events
        self.spans: list[tuple[str, str, int, int]] = []  # (planner, case_id, reset time, last state time) [ns]
        extra = list(bridge_args or [])
        if view is not None and view.url:
            extra += ["--view-connect", view.url, "--view-recording-id", view.recording_id]
        self.bridge = _spawn(["-m", "deploy.bridge", "--listen", self.endpoint, "--namespace", self.ns,
                              "--time-factor", str(time_factor), "--noise", config.arena.noise,
                              "--stage", "semantic", "--progress-every", "30", *common, *extra],
                             out_dir / "bridge.log")
        zcfg = dataclasses.replace(config.zenoh, connect=[self.endpoint], listen=["tcp/127.0.0.1:0"])
        self.session = open_session(zcfg)
        self.states = self.session.declare_subscriber(self.topics.sim_state, zenoh.handlers.FifoChannel(100_000))
        self.statuses = self.session.declare_subscriber(status_key(self.ns), zenoh.handlers.FifoChannel(10_000))
        if self._next_state(30.0) is None:
            raise RuntimeError(f"the bridge published no sim/state within 30 s (see {out_dir / 'bridge.log'})")

    def _next_state(self, timeout_s: float) -> dict | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.bridge.poll() is not None:
                raise RuntimeError(f"the bridge exited with {self.bridge.returncode} (see bridge.log)")
            sample = self.states.try_recv()
            if sample is None:
                time.sleep(0.002)
                continue
            try:
                return json.loads(sample.payload.to_bytes())
            except ValueError:
                continue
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
        if planner in CLASSIC_KINDS:
            return _spawn(["-m", "deploy.planner", "--kind", planner, *common], self.out_dir / f"planner_{safe}.log")
        return _spawn(["-m", "deploy.agent", "--model", planner, "--stage", model_stage(planner), "--goal-tolerance",
                       "0", *common], self.out_dir / f"planner_{safe}.log")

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
            out = []
            for i, case in enumerate(cases):
                if proc.poll() is not None:
                    raise RuntimeError(f"planner {planner} exited with {proc.returncode} (see its log)")
                traj = self._run_case(planner, case)
                out.append(traj)
                progress(planner, i, case, traj)
                self._log_run(planner, case, traj)
            return out
        finally:
            _finish(proc)

    def _log_run(self, planner: str, case: EvalCase, traj: Trajectory) -> None:
        if self.view is None:
            return
        import rerun as rr

        self.view.recording.log("arena/events", rr.TextLog(f"{planner_label(planner)} {case.case_id}: {traj.outcome}"))

    def _run_case(self, planner: str, case: EvalCase) -> Trajectory:
        limit = self.config.evaluation.time_limit_s
        episode, reset_ns = self._reset(case)
        wall_deadline = time.monotonic() + limit / max(self.time_factor, 0.25) * 3.0 + 30.0
        rows = []
        outcome = "failed"
        while time.monotonic() < wall_deadline:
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
            rows = [{"episode_time_s": 0.0, "pose": list(case.scenario.robot_pose), "in_collision": False,
                     "human_clearance": 10.0, "robot_clearance": 10.0}]
        return Trajectory(
            t=[float(r["episode_time_s"]) for r in rows], xy=[r["pose"][:2] for r in rows],
            contact=[bool(r["in_collision"]) for r in rows],
            human_clearance=[float(r["human_clearance"]) for r in rows],
            robot_clearance=[float(r["robot_clearance"]) for r in rows],
            outcome=outcome, theta=[float(r["pose"][2]) for r in rows])

    def close(self) -> None:
        from common.transport import close_session

        for sub in (self.states, self.statuses):
            try:
                sub.undeclare()
            except Exception as e:  # already closed
                log.debug("undeclare: %s", e)
        close_session(self.session)
        _finish(self.bridge)


# ---- outputs ---------------------------------------------------------------------------------------
def planner_label(planner: str) -> str:
    return planner if planner in CLASSIC_KINDS else Path(planner).stem


def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _draw_world(ax, scenario) -> None:
    from matplotlib.patches import Circle, Polygon, Rectangle

    half = scenario.size / 2
    ax.add_patch(Rectangle((-half, -half), scenario.size, scenario.size, fill=False, lw=2, color="black"))
    for ob in scenario.obstacles:
        if ob.kind == "circle":
            ax.add_patch(Circle(ob.center, ob.radius, color="0.5"))
        else:
            ax.add_patch(Polygon(ob.vertices, closed=True, color="0.5"))
    for m in scenario.movers:
        color = {"human": "tab:orange", "robot": "tab:purple"}.get(m.kind, "tab:brown")
        ax.add_patch(Circle(m.position, m.radius, fill=False, ls="--", color=color))
    ax.plot(*scenario.robot_pose[:2], "ks", ms=7)
    ax.plot(*scenario.goal, "r*", ms=14)
    ax.set_xlim(-half - 0.1, half + 0.1)
    ax.set_ylim(-half - 0.1, half + 0.1)
    ax.set_aspect("equal")


def plot_paths(out_dir: Path, cases: list[EvalCase], results: dict[str, list[Trajectory]], max_plots: int) -> list:
    """One PNG per scenario group (the paper protocol: per goal, its 3 runs together)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[int]] = {}
    for i, case in enumerate(cases):
        key = f"g{case.goal_index:02d}" if case.protocol == "paper" else case.case_id
        groups.setdefault(key, []).append(i)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    files = []
    for key, idx in list(groups.items())[:max_plots]:
        fig, ax = plt.subplots(figsize=(5, 5))
        _draw_world(ax, cases[idx[0]].scenario)
        for p, (planner, trajs) in enumerate(results.items()):
            for n, i in enumerate(idx):
                t = trajs[i]
                ax.plot(t.xy[:, 0], t.xy[:, 1], color=colors[p % len(colors)], lw=1.2, alpha=0.85,
                        label=planner_label(planner) if n == 0 else None)
                ax.plot(*t.xy[-1], "o" if t.outcome == "goal" else "x", color=colors[p % len(colors)], ms=5)
        ax.set_title(f"{cases[idx[0]].case_id.rsplit('-r', 1)[0]} ({len(idx)} run(s), movers at start dashed)",
                     fontsize=8)
        ax.legend(fontsize=7, loc="upper left")
        path = out_dir / f"paths_{key}.png"
        fig.savefig(path, dpi=90, bbox_inches="tight")
        plt.close(fig)
        files.append(path)
    return files


def plot_boxes(out_dir: Path, rows: list[dict], planners: list[str]) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for field, unit, name in (("time_to_goal", "s", "time"), ("path_length", "m", "distance")):
        data = [[r[field] for r in rows if r["planner"] == planner_label(p) and r["success"]
                 and math.isfinite(r[field])] for p in planners]
        fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(planners), 4))
        ax.boxplot([d if d else [math.nan] for d in data])
        ax.set_xticks(range(1, len(planners) + 1), [f"{planner_label(p)}\n(n={len(d)})" for p, d in
                                                    zip(planners, data, strict=True)], fontsize=8)
        ax.set_ylabel(f"{name} [{unit}], successful runs")
        path = out_dir / f"box_{name}.png"
        fig.savefig(path, dpi=90, bbox_inches="tight")
        plt.close(fig)
        files.append(path)
    return files


# ---- command line ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m deploy.evaluate", conflict_handler="resolve",
                                     description="Evaluate planners (nav, dwa, model files) on the paper's protocol or "
                                                 "on seeded scenarios; writes a markdown table, a CSV and plots.")
    parser.add_argument("--planners", nargs="+", required=True, metavar="P",
                        help="nav, dwa, and/or paths of model files (deploy.agent --model)")
    parser.add_argument("--protocol", choices=PROTOCOLS, default="paper")
    parser.add_argument("--stage", nargs="+", choices=STAGES, default=None,
                        help="seeded protocol: the stages (default all three)")
    parser.add_argument("--scenarios", type=int, default=None, metavar="N",
                        help="seeded protocol: scenarios per stage (default evaluation.seeded_scenarios)")
    parser.add_argument("--noise", choices=NOISE_LEVELS, default=None, help="laser noise level (arena.noise)")
    parser.add_argument("--seed", type=int, default=None, help="protocol seed (evaluation.seed)")
    parser.add_argument("--direct", action="store_true",
                        help="fallback: run in-process against ArenaWorld instead of through the bridge")
    parser.add_argument("--time-factor", type=float, default=4.0, metavar="F",
                        help="bridge mode: simulated seconds per wall second (default 4)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder (default runs/eval-<timestamp>)")
    parser.add_argument("--max-plots", type=int, default=12, help="at most this many path-overlay images")
    parser.add_argument("--record", metavar="DIR", default=None,
                        help="bridge mode: one MCAP per run in DIR/<planner>/<case_id>.mcap (every topic the run "
                             "carries plus the true world)")
    add_common_arguments(parser)
    add_view_arguments(parser)
    return parser


def split_runs(record_dir: Path, spans: list[tuple[str, str, int, int]]) -> int:
    """The bridge's recording of the whole evaluation -> one file per run; returns the number of files."""
    from deploy.ros.recording import Span, split_recording

    source = record_dir / BRIDGE_RECORDING
    files = [Span(record_dir / _safe(planner_label(p)) / f"{_safe(case_id)}.mcap", start, end,
                  {"planner": planner_label(p), "case_id": case_id}) for p, case_id, start, end in spans]
    split_recording(source, files)
    source.unlink()  # every message of a run is in its file; the rest is the time between runs
    return len(files)


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)[-80:]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    # SIGTERM unwinds like Ctrl-C, so the bridge and planner children are stopped on the way out
    signal.signal(signal.SIGTERM, _raise_interrupt)
    config = config_from_args(args)
    overrides = list(args.overrides)
    if args.noise:
        config.arena.noise = args.noise
    if args.seed is not None:
        config.evaluation.seed = args.seed
    if args.time_factor <= 0 and not args.direct:
        print("error: --time-factor must be > 0 (the bridge has no lock-step mode)", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    for p in args.planners:
        if p not in CLASSIC_KINDS and not Path(p).is_file():
            print(f"error: planner {p!r} is neither {' nor '.join(CLASSIC_KINDS)} nor a model file", file=sys.stderr)
            return EXIT_CONFIG_ERROR
    try:
        cases = build_cases(config, args.protocol, args.stage, args.scenarios)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    out_dir = Path(args.out or config.evaluation.out_dir or f"runs/eval-{time.strftime('%Y%m%d-%H%M%S')}")
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "scenarios.json", "w") as f:
        json.dump([{"case_id": c.case_id, "scenario": c.scenario.to_dict()} for c in cases], f)

    if args.direct and (args.record or view_requested(args)):
        print("error: --record and --view need the bridge mode (drop --direct)", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    view = None
    if view_requested(args):
        try:
            view = view_from_args(args, config.view, str(out_dir / "view.rrd"), name="evaluation", shared=True)
        except ViewError as e:
            print(f"error: {e}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
    record_dir = Path(args.record) if args.record else None
    bridge_args = []
    if record_dir is not None:
        record_dir.mkdir(parents=True, exist_ok=True)
        bridge_args = ["--record", str(record_dir / BRIDGE_RECORDING)]
    try:
        runner = DirectRunner(config) if args.direct else BridgeRunner(config, out_dir, args.time_factor, overrides,
                                                                       bridge_args=bridge_args, view=view)
    except BaseException:
        if view is not None:
            view.close()
        raise
    started = time.monotonic()
    total = len(cases) * len(args.planners)
    done = [0]

    def progress(planner: str, i: int, case: EvalCase, traj: Trajectory) -> None:
        done[0] += 1
        m = run_metrics(traj, config.rewards.human_safety_distance, config.rewards.robot_safety_distance)
        elapsed = time.monotonic() - started
        eta = elapsed / done[0] * (total - done[0])
        print(f"[{done[0]}/{total}] {planner_label(planner)} {case.case_id}: {m.outcome} "
              f"t={m.duration:.1f} s d={m.path_length:.2f} m hits={m.obstacles_hit} "
              f"(elapsed {elapsed:.0f} s, eta {eta:.0f} s)", file=sys.stderr, flush=True)

    results: dict[str, list[Trajectory]] = {}
    try:
        for planner in args.planners:
            results[planner] = runner.run_planner(planner, cases, progress)
    finally:
        runner.close()  # stops the bridge: its recording is complete after this
        if view is not None:
            view.close()
    if record_dir is not None:
        n = split_runs(record_dir, runner.spans)
        print(f"recorded {n} runs in {record_dir}", file=sys.stderr)

    rows, summaries = [], []
    for planner, trajs in results.items():
        metrics = [run_metrics(t, config.rewards.human_safety_distance, config.rewards.robot_safety_distance)
                   for t in trajs]
        summaries.append(aggregate(planner_label(planner), metrics))
        for case, m in zip(cases, metrics, strict=True):
            rows.append({"planner": planner_label(planner), "case_id": case.case_id, "protocol": case.protocol,
                         "stage": case.stage, "goal_index": case.goal_index, "run_index": case.run_index,
                         "goal_distance": round(case.goal_distance, 4), "noise": config.arena.noise, **m.to_dict()})
    write_csv(out_dir / "runs.csv", rows)
    with open(out_dir / "trajectories.json", "w") as f:
        json.dump({planner_label(p): {c.case_id: {"t": t.t.round(3).tolist(), "xy": t.xy.round(4).tolist(),
                                                  "outcome": t.outcome}
                                      for c, t in zip(cases, trajs, strict=True)} for p, trajs in results.items()}, f)
    images = plot_paths(out_dir, cases, results, args.max_plots) + plot_boxes(out_dir, rows, args.planners)
    table = markdown_table(summaries)
    stages = sorted({c.stage for c in cases})
    command = "python -m deploy.evaluate " + " ".join(shlex.quote(a) for a in argv)
    text = (f"# Evaluation: {args.protocol} protocol\n\n"
            f"- command: `{command}`\n- mode: {runner.mode}\n"
            f"- scenarios: {len(cases)} per planner ({', '.join(stages)}), seed {config.evaluation.seed}, "
            f"time limit {config.evaluation.time_limit_s:g} s, laser noise `{config.arena.noise}`\n"
            f"- distance and time are over successful runs (mean ± std); error = timeout, left the arena, "
            f"no path or failure; success interval: Wilson 95 %\n"
            f"- wall time: {time.monotonic() - started:.0f} s\n\n{table}")
    (out_dir / "results.md").write_text(text)
    with open(out_dir / "summary.json", "w") as f:
        json.dump({"mode": runner.mode, "command": command, "summaries": [s.to_dict() for s in summaries]}, f,
                  indent=1)
    print(text)
    print(f"wrote {out_dir}/results.md, runs.csv, summary.json, trajectories.json and {len(images)} images",
          file=sys.stderr)
    return 0
