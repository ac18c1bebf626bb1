"""The training run: replay + actors as children, the DQN loop, weights out, progress, checkpoints.

One call of `train(options)`:

1. resolve the config (defaults < --config < --set < the learner's own flags), pick the run folder
   and run id, write `<run_dir>/config.toml` first (children read exactly that file);
2. open a zenoh session listening on a loopback endpoint (a free port unless --listen is given),
   start `python -m replay` and N x `python -m actors` connected to it (unless --no-spawn);
3. loop: take a prefetched batch, update, broadcast the weights every `learner.weights_every`
   updates, fold in episode/actor/replay reports, print progress, checkpoint periodically;
   With `--view` (`--save FILE.rrd`, `--web`) the training dashboards go to Rerun, and actor 0 logs its
   env 0 into the same recording (it gets the viewer's URL and recording id);
4. stop when the mean success of the last `learner.success_window` episodes reaches
   `learner.success_bound` (on the last stage of a curriculum), or on --max-env-steps /
   --max-minutes, or on SIGINT/SIGTERM; then stop the children and write a final checkpoint and
   `model.pt`.

Curriculum (`--stage curriculum`): one network with the semantic observation layout throughout,
trained on static, then dynamic, then semantic; when the bound is met on a stage the actors are
restarted on the next one. The replay service (and its contents) is kept across stages: the older
stages' transitions are pushed out first-in-first-out as new ones arrive, which eases the switch
instead of starting the new stage from an empty buffer. The success window restarts per stage.

Safety phase (`learner.safety_env_steps`, on by default): when a run whose last stage is `semantic`
meets its bounds, the actors restart with `rewards.safety_human_violation` as the human-violation
penalty and `rewards.safety_human_linger` per avoidable step inside a human's zone (the same switch
as a curriculum stage), training goes on for that many more env steps, and the run stops the next
time the bounds are met. The agent first learns to reach goals with the paper's rewards, then to
keep away from humans at a price the DQN notices (see the config). Meanwhile
the learner screens its weights every `learner.safety_select_every_s` (confirming the promising ones
on more episodes) and ships the version with the fewest human-zone steps among those that reach the
greedy bound (learner/safest.py), not the last one.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import zenoh

from common import wire
from common.arena.observation import ObservationLayout, layout_for
from common.cli import config_from_args
from common.config import STAGES, Config, ConfigError
from common.keys import Keys, new_run_id
from common.network import build_q_network, load_model, save_model, widen_inputs
from common.policy import linear_epsilon
from common.transport import close_session, free_loopback_endpoint, install_signal_handlers, open_session
from learner.broadcast import WeightsBroadcaster
from learner.checkpoint import (
    MODEL_FILE,
    CheckpointError,
    PeriodicCheckpointer,
    git_commit,
    latest_checkpoint,
    load_checkpoint,
)
from learner.dqn import DQNLearner, default_torch_threads
from learner.greedy_eval import GreedyMonitor, combine_results
from learner.progress import Progress
from learner.safest import SafestWeights
from learner.sampler import BatchPrefetcher
from learner.supervisor import Supervisor

log = logging.getLogger("learner")

CURRICULUM = "curriculum"
REPLAY_PATIENCE_S = 30.0  # seconds without an answer from replay before saying what to do
ENDPOINT_FILE = "endpoint.txt"  # the learner's listen endpoint, reused by --resume


@dataclass
class RunSetup:
    """Everything resolved before training starts."""

    config: Config
    stages: list[str]
    run_dir: Path
    run_id: str
    listen: list[str]
    connect: list[str]
    spawn: bool
    num_actors: int
    resume_from: Path | None
    reused_endpoint: bool = False  # --resume after an unclean end: the old endpoint, orphans may reconnect


# ---- setup ------------------------------------------------------------------------------------
def resolve(args: argparse.Namespace) -> RunSetup:
    """Turn the command line into a RunSetup; raises ConfigError with a helpful message."""
    if args.resume:
        run_dir = Path(args.resume)
        config_file = run_dir / "config.toml"
        if not config_file.is_file():
            raise ConfigError(f"--resume {run_dir}: no config.toml there; is it a run folder of `python -m learner`?")
        if args.config:
            raise ConfigError("--resume takes the config of the run folder; drop --config (--set still applies)")
        args.config = str(config_file)
        resume_from = latest_checkpoint(run_dir)
        if resume_from is None:
            raise ConfigError(f"--resume {run_dir}: no checkpoint in {run_dir / 'checkpoints'} (nothing to resume)")
    else:
        resume_from = None
    config = config_from_args(args, exit_on_error=False)  # --config, --set, --connect/--listen/--namespace/--run-id
    stage_arg = args.stage or (_stage_of(config) if resume_from else config.arena.stage)
    learner = config.learner
    if args.max_env_steps is not None:
        learner.max_env_steps = args.max_env_steps
    if args.max_minutes is not None:
        learner.max_minutes = args.max_minutes
    if args.device:
        learner.device = args.device
    if getattr(args, "init_model", None):
        learner.init_model = args.init_model
    if args.actors_per_core is not None:
        learner.actors_per_core = args.actors_per_core
    if args.num_actors is not None:
        learner.num_actors = args.num_actors
    if stage_arg == CURRICULUM:
        stages = list(STAGES)
        config.arena.semantic_observation = True  # one network, one layout for every stage
        config.learner.curriculum = True
    elif stage_arg in STAGES:
        stages = [stage_arg]
    else:
        raise ConfigError(f"unknown stage {stage_arg!r}; allowed: {', '.join(STAGES)}, {CURRICULUM}")
    config.arena.stage = stages[0]
    if learner.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda asked for, but torch sees no CUDA device here; use --device cpu")

    if resume_from is None:
        run_dir = Path(args.run_dir or learner.run_dir or f"runs/{stage_arg}-{time.strftime('%Y%m%d-%H%M%S')}")
        if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
            raise ConfigError(f"{run_dir} already holds a run; use --resume {run_dir} or pick another --run-dir")
    learner.run_dir = str(run_dir)
    run_id = config.zenoh.run_id or new_run_id()
    config.zenoh.run_id = run_id

    listen = list(args.listen) if args.listen else _default_listen(config, run_dir if resume_from else None)
    connect = list(config.zenoh.connect)
    # the written config is the children's: they listen on a free loopback port and get --connect
    config.zenoh.listen = ["tcp/127.0.0.1:0"]
    num_actors = learner.num_actors or max(1, learner.actors_per_core * (os.cpu_count() or 1))
    if args.no_spawn and stage_arg == CURRICULUM:
        raise ConfigError("--stage curriculum restarts the actors at every stage, so it needs them as children; "
                          "drop --no-spawn")
    if args.no_spawn and stages[-1] == "semantic" and learner.safety_env_steps > 0:
        print("note: --no-spawn: the safety phase restarts the actors, so it needs them as children; this run "
              "stops when the bounds are first met (learner.safety_env_steps=0)", file=sys.stderr)
        learner.safety_env_steps = 0
    saved = run_dir / ENDPOINT_FILE
    reused = bool(resume_from and saved.is_file() and listen == [saved.read_text().strip()])
    return RunSetup(config.validate(), stages, run_dir, run_id, listen, connect, not args.no_spawn, num_actors,
                    resume_from, reused)


def _stage_of(config: Config) -> str:
    return CURRICULUM if config.learner.curriculum else config.arena.stage


def _default_listen(config: Config, previous_run_dir: Path | None) -> list[str]:
    """A concrete loopback endpoint (children need a port to connect to); reuse the old one on --resume.

    Reusing it lets children orphaned by a killed learner reconnect, so the new learner can stop them.
    """
    if previous_run_dir is not None:
        saved = previous_run_dir / ENDPOINT_FILE
        if saved.is_file():
            endpoint = saved.read_text().strip()
            if endpoint and _port_free(endpoint):
                return [endpoint]
    configured = [ep for ep in config.zenoh.listen if not ep.endswith(":0")]
    return configured or [free_loopback_endpoint()]


def _port_free(endpoint: str) -> bool:
    import socket

    host, _, port = endpoint.partition("/")[2].rpartition(":")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            # as a listener binds: connections of the killed learner left in TIME_WAIT do not make it busy
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host.strip("[]"), int(port)))
        return True
    except (OSError, ValueError):
        return False


# ---- the run ----------------------------------------------------------------------------------
class Training:
    """The state of one run; `run()` is the loop. Built by `train()`."""

    def __init__(self, setup: RunSetup, session, stop_event: threading.Event) -> None:
        self.setup = setup
        self.config = config = setup.config
        self.session = session
        self.stop_event = stop_event
        self.keys = Keys(config.zenoh.namespace, setup.run_id)
        self.run_id = setup.run_id
        self.git_commit = git_commit() or ""  # the code the run starts from (the tree may move on meanwhile)
        self.stage_index = 0
        self.layout = layout_for(setup.stages[0], config.arena.num_beams, config.arena.semantic_observation)
        lc = config.learner
        torch.manual_seed(lc.seed)
        default_torch_threads(lc.device)
        self.dqn = DQNLearner(
            build_q_network(self.layout, config.network),
            build_q_network(self.layout, config.network),
            lr=lc.learning_rate,
            double_dqn=lc.double_dqn,
            loss=lc.loss,
            grad_clip=lc.grad_clip,
            target_sync_steps=lc.target_sync_steps,
            average_tau=lc.average_tau,
            device=lc.device,
        )
        self.progress = Progress(run_dir=setup.run_dir, window=lc.success_window)
        self.checkpointer = PeriodicCheckpointer(setup.run_dir, lc.checkpoint_every_s)
        self.weights_version = 0
        self.stop_reason = ""
        self.solved = False
        self.safety_from_env_steps: int | None = None  # env steps when the safety phase began; None = not yet
        self.safest = SafestWeights(lc.greedy_bound("semantic"))
        self.last_safety_select_s = -float("inf")  # learner time of the last selection evaluation
        if setup.resume_from is not None:
            self._restore(setup.resume_from)
        elif lc.init_model:
            self._init_from_model(lc.init_model)
        self.broadcaster = WeightsBroadcaster(session, self.keys, self.run_id, self.layout.name, config.network.hidden)
        self.prefetcher = BatchPrefetcher(
            session, self.keys, self.run_id, lc.batch_size, lc.batches_per_request, lc.prefetch_batches,
            obs_size=self.layout.size, device=lc.device,
        )
        self.episodes_sub = session.declare_subscriber(self.keys.episodes_all, zenoh.handlers.FifoChannel(4096))
        self.actor_stats_sub = session.declare_subscriber(self.keys.actor_stats_all, zenoh.handlers.RingChannel(256))
        self.replay_stats_sub = session.declare_subscriber(self.keys.replay_stats, zenoh.handlers.RingChannel(16))
        self.rejected = 0
        self.supervisor: Supervisor | None = None
        self.greedy = GreedyMonitor(config, self.layout, setup.run_dir)
        self.greedy_passes = 0  # consecutive greedy gate checks passed
        self.view = None  # common.view.ViewSession with --view: actor 0 logs into it, dashboards below
        self.dashboard = None

    @property
    def stage(self) -> str:
        return self.setup.stages[self.stage_index]

    @property
    def phase(self) -> str:
        """The stage, marked while the safety phase runs, for progress lines and reports."""
        return f"{self.stage}+safety" if self.safety_from_env_steps is not None else self.stage

    @property
    def epsilon(self) -> float:
        ac = self.config.actor
        return linear_epsilon(self.progress.env_steps, ac.epsilon_start, ac.epsilon_end, ac.epsilon_decay_steps)

    # ---- children -------------------------------------------------------------------------
    def start_children(self) -> None:
        endpoint = self.setup.listen[0]
        self._stop_orphans()
        (self.setup.run_dir / ENDPOINT_FILE).write_text(endpoint + "\n")
        self.supervisor = Supervisor(
            self.session, self.keys, self.run_id, self.setup.run_dir, self.setup.run_dir / "config.toml", endpoint,
            namespace=self.config.zenoh.namespace,
        )
        self.supervisor.add_replay()
        self._add_actors()
        self.supervisor.start()
        print(f"started replay + {self.setup.num_actors} actors (logs in {self.setup.run_dir / 'logs'})", flush=True)

    def _add_actors(self) -> None:
        extra = ["--set", "arena.semantic_observation=true"] if self.config.arena.semantic_observation else []
        if self.safety_from_env_steps is not None:
            extra += ["--set", f"rewards.human_violation={self.config.rewards.safety_human_violation!r}",
                      "--set", f"rewards.human_linger={self.config.rewards.safety_human_linger!r}"]
        lc = self.config.learner
        view_args = []
        if self.view is not None and self.view.url:
            view_args = ["--view-connect", self.view.url, "--view-recording-id", self.view.recording_id]
        self.supervisor.add_actors(self.setup.num_actors, self.stage, lc.seed + 17 * self.stage_index, extra,
                                   niceness=lc.actor_niceness, first_actor_extra=view_args)

    def attach_view(self, view) -> None:
        """Show the run in `view` (a shared `ViewSession`): dashboards here, actor 0's env 0 there."""
        from common.view import TrainingDashboard

        self.view = view
        self.dashboard = TrainingDashboard(view.recording, self.config.view)

    def _stop_orphans(self) -> None:
        """Children of a killed earlier learner of this run may still be up: stop them before spawning.

        Only after an unclean end: a learner that finished removes its endpoint file.
        """
        if self.setup.resume_from is None or not self.setup.reused_endpoint:
            return
        # give orphans time to reconnect to the reused endpoint: zenoh retries a lost connect endpoint with a
        # backoff of up to 4 s (connect/retry defaults), so 3 s was too short to see them
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline:
            if _alive_tokens(self.session, self.keys):
                break
            time.sleep(0.2)
        tokens = _alive_tokens(self.session, self.keys)
        if not tokens:
            return
        print(f"stopping {len(tokens)} process(es) left over from the earlier run: {', '.join(tokens)}", flush=True)
        self.session.put(self.keys.control, wire.encode(wire.Control(command="stop"), self.run_id))
        deadline = time.monotonic() + 15.0
        while _alive_tokens(self.session, self.keys) and time.monotonic() < deadline:
            time.sleep(0.2)

    def next_stage(self) -> None:
        """Curriculum: restart the actors on the next stage; keep replay, network and counters."""
        self.stage_index += 1
        print(f"success bound met: moving on to stage {self.stage}", flush=True)
        self._restart_actors()

    def start_safety_phase(self) -> None:
        """Restart the actors with the safety phase's human-violation penalties; keep everything else."""
        self.safety_from_env_steps = self.progress.env_steps
        rewards = self.config.rewards
        print(f"success bound met on {self.stage}: safety phase, human-violation penalty "
              f"{rewards.human_violation:g} -> {rewards.safety_human_violation:g} per entry and "
              f"{rewards.human_linger:g} -> {rewards.safety_human_linger:g} per avoidable step inside, "
              f"for {self.config.learner.safety_env_steps} more env steps", flush=True)
        self._restart_actors()

    def _restart_actors(self) -> None:
        """New actors for a new stage or phase; replay, network and counters carry on."""
        self.supervisor.stop_children("actor")
        # the stopped actors' last stats are still queued: taken in after forget_actors they would count
        # their env steps a second time on top of the kept total
        self._drain_reports()
        self.progress.forget_actors()
        self.progress.reset_window()
        self.greedy_passes = 0
        self._add_actors()
        self.supervisor.start()

    def _safety_phase_due(self) -> bool:
        return (self.stage == "semantic" and self.config.learner.safety_env_steps > 0
                and self.safety_from_env_steps is None)

    def _safety_phase_unfinished(self) -> bool:
        return (self.safety_from_env_steps is not None
                and self.progress.env_steps - self.safety_from_env_steps < self.config.learner.safety_env_steps)

    # ---- resume -----------------------------------------------------------------------------
    def checkpoint_state(self) -> dict:
        ac = self.config.actor
        return {
            "learner": self.dqn.state_dict(),
            "counters": {
                "updates": self.dqn.updates,
                "env_steps": self.progress.env_steps,
                "episodes": self.progress.episodes,
                "weights_version": self.weights_version,
                "stage_index": self.stage_index,
                "safety_from_env_steps": -1 if self.safety_from_env_steps is None else self.safety_from_env_steps,
                "elapsed_s": self.progress.elapsed_s,
            },
            "safest": self.safest.state_dict(),
            "epsilon": {
                "start": ac.epsilon_start,
                "end": ac.epsilon_end,
                "decay_steps": ac.epsilon_decay_steps,
                "env_steps": self.progress.env_steps,
                "value": self.epsilon,
            },
            "progress": self.progress.state_dict(),
            "stages": list(self.setup.stages),
            "layout": self.layout.name,
        }

    def _init_from_model(self, path: str) -> None:
        """Start from a trained model's weights (fine-tuning); optimizer and counters start fresh."""
        try:
            net, meta = load_model(path)
        except (OSError, ValueError) as e:
            raise ConfigError(f"--init-model {path}: {e}") from None
        model_layout = ObservationLayout.from_dict(meta["layout"])
        if model_layout != self.layout:
            # the semantic layout only appends inputs: a static/dynamic agent can start a semantic one
            if model_layout.num_beams == self.layout.num_beams and not model_layout.semantic and self.layout.semantic:
                net = widen_inputs(net, self.layout.size)
            else:
                raise ConfigError(f"--init-model {path} has layout {model_layout.name}, this run trains "
                                  f"{self.layout.name}")
        if list(net.hidden) != list(self.config.network.hidden):
            raise ConfigError(f"--init-model {path} has hidden widths {list(net.hidden)}, this run's network is "
                              f"{self.config.network.hidden}; pass --set network.hidden={list(net.hidden)}")
        self.dqn.net.load_state_dict(net.state_dict())
        self.dqn.sync_target()
        print(f"network initialised from {path} (trained on {meta.get('stage')})", flush=True)

    def _restore(self, path: Path) -> None:
        state = load_checkpoint(path, map_location=self.dqn.device)
        if state.get("layout") != self.layout.name:
            raise CheckpointError(
                f"{path} was trained with layout {state.get('layout')}, this run uses {self.layout.name}"
            )
        self.dqn.load_state_dict(state["learner"])
        self.progress.load_state_dict(state["progress"])
        counters = state["counters"]
        self.weights_version = int(counters["weights_version"])
        self.stage_index = min(int(counters.get("stage_index", 0)), len(self.setup.stages) - 1)
        safety_from = int(counters.get("safety_from_env_steps", -1))
        self.safety_from_env_steps = safety_from if safety_from >= 0 else None
        self.safest.load_state_dict(state.get("safest"))
        print(
            f"resumed from {path}: {self.dqn.updates} updates, {self.progress.env_steps} env steps, "
            f"{self.progress.episodes} episodes, weights v{self.weights_version}, stage {self.stage}",
            flush=True,
        )

    # ---- the loop ---------------------------------------------------------------------------
    def run(self) -> None:
        lc = self.config.learner
        self.prefetcher.start()
        self.broadcaster.publish(self.dqn.net, self.weights_version, self.epsilon, self.progress.env_steps)
        last_patience_note = time.monotonic()
        while not self.stop_event.is_set():
            self._drain_reports()
            batch = self.prefetcher.get(timeout=0.05)
            if batch is not None:
                metrics = self.dqn.update(batch)
                self.progress.add_update(metrics)
                if self.dqn.updates % lc.weights_every == 0:
                    self.weights_version += 1
                    self.broadcaster.publish(self.dqn.net, self.weights_version, self.epsilon, self.progress.env_steps)
            elif self.prefetcher.seconds_without_reply > REPLAY_PATIENCE_S:
                if time.monotonic() - last_patience_note > REPLAY_PATIENCE_S:
                    last_patience_note = time.monotonic()
                    print(self._replay_advice(), file=sys.stderr, flush=True)
            record = self.progress.maybe_report(epsilon=self.epsilon, weights_version=self.weights_version,
                                                stage=self.phase)
            if record is not None and self.dashboard is not None:
                self._log_dashboard(record)
            if self.greedy.periodic_due():
                self._greedy_evaluation("periodic")
            if self._safety_select_due():
                self._safety_select()
            if self.checkpointer.due():
                self.checkpointer.save(self.checkpoint_state(), self.dqn.updates)
            if self._should_stop():
                break
        if self.stop_event.is_set() and not self.stop_reason:
            self.stop_reason = "interrupted"

    def _should_stop(self) -> bool:
        lc = self.config.learner
        p = self.progress
        bounds_due = p.window_full() and p.success_rate >= lc.success_bound and not self._safety_phase_unfinished()
        if bounds_due and self._greedy_gate_passed():
            if self.stage_index + 1 < len(self.setup.stages):
                self.next_stage()
                return False
            if self._safety_phase_due():
                self.start_safety_phase()
                return False
            after = " after the safety phase" if self.safety_from_env_steps is not None else ""
            self.stop_reason = f"success bound {lc.success_bound} reached ({p.success_rate:.2f} over {p.window}){after}"
            self.solved = True
            return True
        if lc.max_env_steps and p.env_steps >= lc.max_env_steps:
            self.stop_reason = f"--max-env-steps {lc.max_env_steps} reached"
            return True
        if lc.max_minutes and p.elapsed_s >= lc.max_minutes * 60.0:
            self.stop_reason = f"--max-minutes {lc.max_minutes} reached"
            return True
        return False

    def _greedy_evaluation(self, reason: str, episodes: int | None = None, seed: int | None = None):
        return self.greedy.evaluate(
            self.dqn.policy_net, self.weights_version, self.stage, time_s=self.progress.elapsed_s,
            env_steps=self.progress.env_steps, updates=self.dqn.updates, reason=reason, episodes=episodes,
            seed=seed,
        )

    def _safety_select_due(self) -> bool:
        every = self.config.learner.safety_select_every_s
        return (self.safety_from_env_steps is not None and every > 0
                and self.progress.elapsed_s - self.last_safety_select_s >= every)

    def _safety_select(self) -> None:
        """Evaluate the current weights as a candidate for the shipped model (learner/safest.py)."""
        lc = self.config.learner
        self.last_safety_select_s = self.progress.elapsed_s
        result = self._greedy_evaluation("safety-select", lc.safety_select_episodes)
        if not self.safest.better(result):  # only a screen that beats the kept version is worth confirming
            return
        seeds = [lc.greedy_seed]
        if lc.safety_confirm_episodes > 0:
            seeds.append(lc.greedy_seed + 1)
            confirm = self._greedy_evaluation("safety-confirm", lc.safety_confirm_episodes, seeds[-1])
            result = combine_results(result, confirm)
        if self.safest.consider(result, self.dqn.policy_net, env_steps=self.progress.env_steps,
                                updates=self.dqn.updates, weights_version=self.weights_version,
                                time_s=round(self.progress.elapsed_s, 3), seeds=seeds):
            print(f"safest weights so far: v{self.weights_version}, human-zone steps/episode "
                  f"{result.human_violation_steps_per_episode:.2f} at {result.success_rate:.1%} success", flush=True)

    def _greedy_gate_passed(self) -> bool:
        """The training bound is met: does the greedy policy also reach the stage's greedy bound?"""
        bound = self.config.learner.greedy_bound(self.stage)
        if bound <= 0:
            return True
        if not self.greedy.gate_due():
            return False
        if self._greedy_evaluation("gate").success_rate >= bound:
            self.greedy_passes += 1
        else:
            self.greedy_passes = 0
        return self.greedy_passes >= self.config.learner.greedy_passes

    def _drain_reports(self) -> None:
        for sub, kind, handle in (
            (self.episodes_sub, wire.Episodes, self._on_episodes),
            (self.actor_stats_sub, wire.ActorStats, self.progress.add_actor_stats),
            (self.replay_stats_sub, wire.ReplayStats, self.progress.add_replay_stats),
        ):
            for _ in range(1000):  # bounded per loop turn, so updates keep going under a flood
                sample = sub.try_recv()
                if sample is None:
                    break
                try:
                    handle(wire.decode(sample.payload.to_bytes(), kind, self.run_id))
                except wire.WireError as e:
                    self.rejected += 1
                    log.warning("rejected a message on %s: %s", sample.key_expr, e)

    def _on_episodes(self, message) -> None:
        for result in message.results:
            self.progress.add_episode(result, stage=self.stage)

    def _log_dashboard(self, record: dict) -> None:
        """One point per progress report (`Progress.maybe_report`'s record: its windows are the report's)."""
        self.dashboard.maybe_log(
            record["env_steps"], success_rate=record["success_rate"], mean_return=record["mean_return"],
            loss=record["loss"], mean_q=record["mean_q"], epsilon=record["epsilon"],
            env_steps_per_s=record["env_steps_per_s"], updates_per_s=record["updates_per_s"],
            replay_size=record["replay"].get("size"), weight_version_lag=record["version_lag"],
        )

    def _replay_advice(self) -> str:
        ep = self.setup.listen[0] if self.setup.listen else "<endpoint>"
        if self.setup.spawn:
            return (f"no answer from the replay service for {self.prefetcher.seconds_without_reply:.0f} s "
                    f"({self.prefetcher.state}); see {self.setup.run_dir / 'logs' / 'replay.log'}")
        return (f"no answer from the replay service for {self.prefetcher.seconds_without_reply:.0f} s: start "
                f"`python -m replay --run-id {self.run_id} --run-dir {self.setup.run_dir} --connect {ep}` "
                f"(and the actors with the same --run-id/--connect), or drop --no-spawn")

    # ---- the end ----------------------------------------------------------------------------
    def finish(self, started: float) -> Path:
        """Stop the children and threads, write the final checkpoint and the model; returns the model path."""
        if self.supervisor is not None:
            self.supervisor.stop()
            (self.setup.run_dir / ENDPOINT_FILE).unlink(missing_ok=True)  # a clean end: no orphans to look for
        self.prefetcher.stop()
        self._drain_reports()
        record = self.progress.maybe_report(epsilon=self.epsilon, weights_version=self.weights_version,
                                            stage=self.phase, force=True)
        if record is not None and self.dashboard is not None:
            self._log_dashboard(record)
        self.checkpointer.save(self.checkpoint_state(), self.dqn.updates)
        model_path = self.setup.run_dir / MODEL_FILE
        shipped = self.dqn.policy_net.to("cpu")
        if self.safest.weights is not None:
            shipped = build_q_network(self.layout, self.config.network)
            shipped.load_state_dict(self.safest.weights)
            print(f"shipping the safest weights of the safety phase (v{self.safest.record['weights_version']}, "
                  f"{self.safest.record['env_steps']} env steps), not the last (v{self.weights_version})", flush=True)
        save_model(model_path, shipped, {
            "layout": self.layout,
            "stage": CURRICULUM if len(self.setup.stages) > 1 else self.stage,
            "stages_done": self.setup.stages[: self.stage_index + (1 if self.solved else 0)],
            "config": self.config.to_dict(),
            "training_time_s": self.progress.elapsed_s,
            "this_session_s": time.monotonic() - started,
            "env_steps": self.progress.env_steps,
            "updates": self.dqn.updates,
            "episodes": self.progress.episodes,
            "success_rate": self.progress.success_rate,
            "weights_version": self.weights_version,
            "stop_reason": self.stop_reason,
            "safety_from_env_steps": self.safety_from_env_steps,  # None: no safety phase ran
            "selected": self.safest.record,  # None: the last weights are shipped
            "git_commit": self.git_commit,
            "run_id": self.run_id,
        })
        return model_path

    def close(self) -> None:
        for sub in (self.episodes_sub, self.actor_stats_sub, self.replay_stats_sub):
            try:
                sub.undeclare()
            except Exception as e:
                log.debug("undeclare failed: %s", e)
        self.broadcaster.close()
        self.progress.close()


def _alive_tokens(session, keys: Keys) -> list[str]:
    try:
        replies = session.liveliness().get(keys.alive_all, timeout=1.0)
        return sorted(str(r.ok.key_expr).split("/alive/", 1)[-1] for r in replies if r.ok is not None)
    except Exception:
        return []


def train(args: argparse.Namespace) -> int:
    """Run `python -m learner` with parsed arguments; returns the exit code."""
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        setup = resolve(args)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    setup.run_dir.mkdir(parents=True, exist_ok=True)
    (setup.run_dir / "config.toml").write_text(setup.config.to_toml())
    print(f"run {setup.run_id} in {setup.run_dir} ({' -> '.join(setup.stages)}), listening on "
          f"{', '.join(setup.listen)}", flush=True)
    stop_event = threading.Event()
    install_signal_handlers(stop_event)
    started = time.monotonic()
    view = None
    if view_requested(args):
        from common.view import ViewError, view_from_args

        try:  # shared: a viewer process writes the file, so actor 0 can log into the same recording
            view = view_from_args(args, setup.config.view, f"{setup.run_dir}/view.rrd", name=setup.run_id, shared=True)
        except ViewError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"view: {_view_where(view)}", flush=True)
    try:
        session = open_session(setup.config.zenoh, listen=setup.listen, connect=setup.connect)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        if view is not None:
            view.close()
        return 2
    training = None
    try:
        training = Training(setup, session, stop_event)
        if view is not None:
            training.attach_view(view)
        if setup.spawn:
            training.start_children()
        training.run()
        model_path = training.finish(started)
        print(f"stopped: {training.stop_reason}; model written to {model_path}", flush=True)
        return 0
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if training is not None:
            if training.supervisor is not None:
                training.supervisor.stop()  # idempotent: nothing left after finish()
            training.prefetcher.stop()
            training.close()
        close_session(session)
        if view is not None:
            view.close()  # after the children: actor 0 has stopped logging into the viewer


def view_requested(args: argparse.Namespace) -> bool:
    """Whether the command line asks for the Rerun view (without importing rerun when it does not)."""
    return bool(getattr(args, "view", False) or getattr(args, "save", None) or getattr(args, "web", False))


def _view_where(view) -> str:
    if view.mode == "web":
        return f"Rerun web viewer at {view.viewer.web_url}"
    if view.mode == "save":
        return f"Rerun recording {view.path} (open it with `rerun {view.path}`)"
    return "a native Rerun viewer"

