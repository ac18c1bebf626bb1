"""The learner's loop: batches in, updates, weights out, reports folded in, phases announced, checkpoints.

Each turn of `Training.run()`:

1. fold in what the actors and the replay service reported (learner/intake.py);
2. take a prefetched batch (learner/sampler.py) and update the DQN; with `replay.prioritized` send
   the batch's new priorities back to the replay (learner/priorities.py); every
   `learner.weights_every` updates broadcast the weights (learner/broadcast.py). A batch the DQN
   skips (a non-finite loss or gradient, learner/dqn.py) is logged and counted (`skipped_batches`
   in metrics.jsonl);
3. print and log progress (and the Rerun dashboard with --view); start greedy evaluations for the
   learning curve, and in the safety phase the screening of the shipped weights (learner/selection.py),
   and take in the results of those that finished: the evaluator (learner/evaluator.py) plays them
   on this thread, or with `learner.evaluator = "process"` in a child process meanwhile;
4. checkpoint every `learner.checkpoint_every_s`;
5. when the current phase is done (learner/schedule.py: success bounds, greedy gate, its minimum of
   env steps; the gate's round starts when the bounds are met and ends the phase when it passes),
   announce the next phase to the actors on `control/phase`, or stop after the last and
   ship the weights that passed the gate (or the safety phase's safest, `shipped_selection`);
   also stop on `learner.max_env_steps`, `learner.max_minutes`, SIGINT/SIGTERM.

A run that cannot go on stops cleanly with `failure` saying why (the learner then exits non-zero): a
child that keeps failing (learner/supervisor.py calls `fail`), or a disk that is full. A write that
finds no space (metrics, episodes, checkpoints, the model) stops the loop; `finish` writes what still
fits, and checkpoints are written whole or not at all, so the last good checkpoint stays.

The success window counts only the current phase's episodes (each result carries its phase index);
env steps are the actors' own counters, which a phase change does not reset, so none is counted twice.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from pathlib import Path

import torch

from common import wire
from common.arena.observation import arena_layout
from common.keys import Keys
from common.network import build_q_network, save_model, state_to_arrays
from common.policy import linear_epsilon
from learner.broadcast import WeightsBroadcaster
from learner.checkpoint import MODEL_FILE, PeriodicCheckpointer, disk_full_message, git_commit, out_of_space
from learner.dqn import DQNLearner, default_torch_threads
from learner.evaluator import Evaluator, periodic_round
from learner.intake import ReportIntake
from learner.latest import LatestPublisher
from learner.priorities import PriorityPublisher
from learner.progress import Progress
from learner.reports import ReportBounds
from learner.sampler import BatchPrefetcher
from learner.schedule import CURRICULUM, Schedule
from learner.selection import GreedyGate, SafetySelection
from learner.setup import RunSetup, init_from_model, resume

log = logging.getLogger("learner")

REPLAY_PATIENCE_S = 30.0  # seconds without an answer from replay before saying what to do


class Training:
    """The state of one run; `run()` is the loop, `finish()` writes the model. Built by `train()`."""

    def __init__(self, setup: RunSetup, session, stop_event: threading.Event) -> None:
        self.setup = setup
        self.config = config = setup.config
        self.session = session
        self.stop_event = stop_event
        self.run_id = setup.run_id
        self.keys = keys = Keys(config.zenoh.namespace, setup.run_id)
        self.git_commit = git_commit() or ""  # the code the run starts from (the tree may move on meanwhile)
        self.layout = arena_layout(config.arena, setup.phases[0].stage)
        lc = config.learner
        torch.manual_seed(lc.seed)
        default_torch_threads(lc.device)
        self.dqn = DQNLearner(
            build_q_network(self.layout, config.network), build_q_network(self.layout, config.network),
            lr=lc.learning_rate, double_dqn=lc.double_dqn, loss=lc.loss, grad_clip=lc.grad_clip,
            target_sync_steps=lc.target_sync_steps, average_tau=lc.average_tau,
            prioritized=config.replay.prioritized, device=lc.device,
        )
        self.progress = Progress(run_dir=setup.run_dir, window=lc.success_window,
                                 bounds=ReportBounds.for_config(config), dueling=config.network.dueling,
                                 prioritized=config.replay.prioritized)
        self.checkpointer = PeriodicCheckpointer(setup.run_dir, lc.checkpoint_every_s)
        self.schedule = Schedule(setup.phases)
        self.evaluator = Evaluator(config, self.layout, setup.run_dir, fail=self.fail)
        self.gate = GreedyGate(config)
        self.gate_passed = False  # the current phase's gate round passed: the phase is done
        self.gate_success = 0.0  # the training success when the last gate round began (its verdict may come later)
        self.selection = SafetySelection(config)
        self.weights_version = 0
        self.stop_reason = ""
        self.failure = ""  # why the run could not go on (set by `fail`); empty for a run that ended well
        self.solved = False
        if setup.resume_from is not None:
            self.weights_version = resume(setup.resume_from, self.dqn, self.progress, self.schedule,
                                          self.selection.safest, self.layout)
        elif lc.init_model:
            init_from_model(self.dqn, lc.init_model, self.layout, config.network)
        self.broadcaster = WeightsBroadcaster(session, keys, self.run_id, self.layout.name, config.network.hidden)
        self.phase_publisher = LatestPublisher(session, keys.phase)
        self.priorities = PriorityPublisher(session, keys, self.run_id) if config.replay.prioritized else None
        self._announce_phase()  # before any actor starts: each asks for it at start-up
        self.prefetcher = BatchPrefetcher(
            session, keys, self.run_id, lc.batch_size, lc.batches_per_request, lc.prefetch_batches,
            obs_size=self.layout.size, device=lc.device,
        )
        self.reports = ReportIntake(session, keys, self.run_id, self.progress, version=lambda: self.weights_version,
                                    phase=lambda: self.schedule.index, stage=lambda: self.stage)
        self.dashboard = None  # a common.view.TrainingDashboard with --view

    @property
    def stage(self) -> str:
        return self.schedule.current.stage

    @property
    def epsilon(self) -> float:
        ac = self.config.actor
        return linear_epsilon(self.progress.env_steps, ac.epsilon_start, ac.epsilon_end, ac.epsilon_decay_steps)

    def attach_view(self, view) -> None:
        """Show the training dashboards in `view` (a shared `ViewSession`; actor 0 logs its env 0 there)."""
        from common.view import TrainingDashboard

        self.dashboard = TrainingDashboard(view.recording, self.config.view)

    # ---- the loop ---------------------------------------------------------------------------
    def fail(self, message: str) -> None:
        """Stop the run because it cannot go on (`message` says why); callable from any thread."""
        if not self.failure:
            self.failure = self.stop_reason = message
        self.stop_event.set()

    def run(self) -> None:
        try:
            self._run()
        except OSError as e:
            if not out_of_space(e):
                raise
            self.fail(disk_full_message(e, "the run stopped", self.setup.run_dir))

    def _run(self) -> None:
        self.prefetcher.start()
        self.broadcaster.publish(self.dqn.net, self.weights_version, self.epsilon, self.progress.env_steps)
        last_patience_note = time.monotonic()
        while not self.stop_event.is_set():
            self.reports.drain()
            batch = self.prefetcher.get(timeout=0.05)
            if batch is not None:
                self._train(batch)
            elif self.prefetcher.seconds_without_reply > REPLAY_PATIENCE_S:
                if time.monotonic() - last_patience_note > REPLAY_PATIENCE_S:
                    last_patience_note = time.monotonic()
                    print(self._replay_advice(), file=sys.stderr, flush=True)
            self._report()
            self.evaluator.poll()
            if self.evaluator.periodic_due():
                self._start_round("periodic", periodic_round())
            if (self.schedule.current.safety and not self.gate_passed and not self.evaluator.running("selection")
                    and self.selection.due(self.progress.elapsed_s)):
                weights = state_to_arrays(self.dqn.policy_net)
                self._start_round("selection", self.selection.screen(
                    weights, elapsed_s=self.progress.elapsed_s, **self._where()), weights)
            if self.checkpointer.due():
                self.checkpointer.save(self.checkpoint_state(), self.dqn.updates)
            if self._should_stop():
                break
        if self.stop_event.is_set() and not self.stop_reason:
            self.stop_reason = "interrupted"

    def _train(self, batch) -> None:
        """One DQN update on `batch`, and every `learner.weights_every` updates a broadcast."""
        metrics = self.dqn.update(batch)
        if metrics is None:
            self.progress.add_skipped_batch()
            if self.dqn.skipped <= 10 or self.dqn.skipped % 1000 == 0:
                log.warning("skipped a batch with a non-finite loss or gradient (%d skipped so far, %d updates)",
                            self.dqn.skipped, self.dqn.updates)
            return
        self.progress.add_update(metrics)
        if self.priorities is not None:
            self.priorities.publish(batch.index, self.dqn.td_errors)
        if self.dqn.updates % self.config.learner.weights_every == 0:
            self.weights_version += 1
            self.broadcaster.publish(self.dqn.net, self.weights_version, self.epsilon, self.progress.env_steps)

    def _should_stop(self) -> bool:
        """Whether the run is over; moves on to the next phase when the current one is done."""
        lc = self.config.learner
        p = self.progress
        bound = self.schedule.current.stop.success_bound
        bound = lc.success_bound if bound is None else bound
        bounds_met = (p.window_full() and p.success_rate >= bound
                      and self.schedule.min_steps_done(p.env_steps))
        if bounds_met and not self.gate_passed:
            if not self.gate.needed(self.stage):
                self.gate_success, self.gate_passed = p.success_rate, True
            elif self.evaluator.gate_due():
                self.gate_success = p.success_rate
                weights = state_to_arrays(self.dqn.policy_net)
                self._start_round("gate", self.gate.judge(self.stage, weights, **self._where(),
                                                          time_s=round(p.elapsed_s, 3)), weights, self._gate_verdict)
        if self.gate_passed and not (self.schedule.current.safety and self.evaluator.running("selection")):
            # (a screen under way may find the safest weights yet: the safety phase ends after it)
            self.gate_passed = False
            if not self.schedule.is_last:
                self._next_phase()
                return False
            after = " after the safety phase" if self.schedule.safety_from_env_steps is not None else ""
            self.stop_reason = f"success bound {bound} reached ({self.gate_success:.2f} over {p.window}){after}"
            self.solved = True
            return True
        if lc.max_env_steps and p.env_steps >= lc.max_env_steps:
            self.stop_reason = f"--max-env-steps {lc.max_env_steps} reached"
            return True
        if lc.max_minutes and p.elapsed_s >= lc.max_minutes * 60.0:
            self.stop_reason = f"--max-minutes {lc.max_minutes} reached"
            return True
        return False

    def _next_phase(self) -> None:
        """Move on: the actors switch on the announcement; replay, network and counters carry on."""
        phase = self.schedule.advance(self.progress.env_steps)
        print(phase.note, flush=True)
        self.progress.reset_window()
        self.gate.reset()
        self._announce_phase()

    def _announce_phase(self) -> None:
        self.phase_publisher.publish(wire.encode(self.schedule.message(self.config.learner.seed), self.run_id))

    def _where(self) -> dict:
        """Where the run is, for the record of weights kept by a round."""
        return {"env_steps": self.progress.env_steps, "updates": self.dqn.updates,
                "weights_version": self.weights_version}

    def _start_round(self, kind: str, steps, weights=None, on_done=None) -> None:
        """Have the evaluator play a round on `weights` (default: a copy of the current ones)."""
        self.evaluator.start(kind, steps, state_to_arrays(self.dqn.policy_net) if weights is None else weights,
                             self.weights_version, self.stage, on_done, time_s=self.progress.elapsed_s,
                             env_steps=self.progress.env_steps, updates=self.dqn.updates)

    def _gate_verdict(self, passed: bool) -> None:
        self.gate_passed = self.gate_passed or passed

    # ---- reports ----------------------------------------------------------------------------
    def _report(self, force: bool = False) -> None:
        record = self.progress.maybe_report(epsilon=self.epsilon, weights_version=self.weights_version,
                                            stage=self.schedule.current.label, force=force)
        if record is not None and self.dashboard is not None:
            self.dashboard.maybe_log(
                record["env_steps"], success_rate=record["success_rate"], mean_return=record["mean_return"],
                loss=record["loss"], mean_q=record["mean_q"], epsilon=record["epsilon"],
                env_steps_per_s=record["env_steps_per_s"], updates_per_s=record["updates_per_s"],
                replay_size=record["replay"].get("size"), weight_version_lag=record["version_lag"],
            )

    def _replay_advice(self) -> str:
        ep = self.setup.listen[0] if self.setup.listen else "<endpoint>"
        waited = f"no answer from the replay service for {self.prefetcher.seconds_without_reply:.0f} s"
        if self.setup.spawn:
            return f"{waited} ({self.prefetcher.state}); see {self.setup.run_dir / 'logs' / 'replay.log'}"
        config = self.setup.run_dir / "config.toml"
        return (f"{waited}: start `python -m replay --run-id {self.run_id} --run-dir {self.setup.run_dir} --connect "
                f"{ep} --config {config}` (and the actors with the same --run-id, --connect and --config), or drop "
                f"--no-spawn")

    # ---- checkpoints and the end ------------------------------------------------------------
    def checkpoint_state(self) -> dict:
        ac = self.config.actor
        return {
            "learner": self.dqn.state_dict(),
            "counters": {
                "updates": self.dqn.updates,
                "env_steps": self.progress.env_steps,
                "episodes": self.progress.episodes,
                "weights_version": self.weights_version,
                **self.schedule.state_dict(),
                "elapsed_s": self.progress.elapsed_s,
            },
            "safest": self.selection.safest.state_dict(),
            "epsilon": {"start": ac.epsilon_start, "end": ac.epsilon_end, "decay_steps": ac.epsilon_decay_steps,
                        "env_steps": self.progress.env_steps, "value": self.epsilon},
            "progress": self.progress.state_dict(),
            "stages": self.schedule.stages,
            "layout": self.layout.name,
        }

    def finish(self, started: float) -> Path | None:
        """Write the final checkpoint and the model (the children are stopped); returns the model path,
        None where the disk had no space for them (then `failure` says so). Evaluations still running
        are dropped."""
        self.prefetcher.stop()
        self.evaluator.close()
        try:
            return self._write_final(started)
        except OSError as e:
            if not out_of_space(e):
                raise
            note = "no final checkpoint and model written"
            self.failure = self.stop_reason = (f"{self.failure}; {note}" if self.failure else
                                               disk_full_message(e, note, self.setup.run_dir))
            return None

    def _write_final(self, started: float) -> Path:
        self.reports.drain()
        self._report(force=True)
        self.checkpointer.save(self.checkpoint_state(), self.dqn.updates)
        model_path = self.setup.run_dir / MODEL_FILE
        selected = self.shipped_selection()
        shipped = self.dqn.policy_net.to("cpu")
        if selected is not None:
            what, kept = selected
            shipped = build_q_network(self.layout, self.config.network)
            shipped.load_state_dict(kept.weights)
            print(f"shipping {what} (v{kept.record['weights_version']}, {kept.record['env_steps']} env steps), "
                  f"not the last (v{self.weights_version})", flush=True)
        stages = self.schedule.stages
        save_model(model_path, shipped, {
            "layout": self.layout,
            "stage": CURRICULUM if len(stages) > 1 else self.stage,
            "stages_done": stages[: self.schedule.current.stage_index + (1 if self.solved else 0)],
            "config": self.config.to_dict(),
            "training_time_s": self.progress.elapsed_s,
            "this_session_s": time.monotonic() - started,
            "env_steps": self.progress.env_steps,
            "updates": self.dqn.updates,
            "episodes": self.progress.episodes,
            "success_rate": self.progress.success_rate,
            "weights_version": self.weights_version,
            "stop_reason": self.stop_reason,
            "safety_from_env_steps": self.schedule.safety_from_env_steps,  # None: no safety phase ran
            "selected": None if selected is None else selected[1].record,  # None: the last weights are shipped
            "git_commit": self.git_commit,
            "run_id": self.run_id,
        })
        return model_path

    def shipped_selection(self):
        """The kept weights to ship instead of the last, as (what, `KeptWeights`), or None: the safety
        phase's safest, else the weights that passed the last phase's gate (`schedule.gate_rule`
        "confirmed", a solved run)."""
        if self.selection.safest.weights is not None:
            return "the safest weights of the safety phase", self.selection.safest
        if self.solved and self.gate.candidate.weights is not None:
            return "the weights that passed the greedy gate", self.gate.candidate
        return None

    def close(self) -> None:
        self.prefetcher.stop()
        self.evaluator.close()
        self.reports.close()
        self.phase_publisher.close()
        if self.priorities is not None:
            self.priorities.close()
        self.broadcaster.close()
        try:
            self.progress.close()
        except OSError as e:  # what a full disk kept in the log files' buffers is lost; the files are closed
            if not out_of_space(e):
                raise
            log.warning("metrics.jsonl / episodes.jsonl: the last lines were not written: %s", e)
