"""One actor process: a batch of arenas stepped with the shared policy, feeding the replay service.

The core (`ActorLoop`) knows nothing about zenoh: it steps the `VectorArena` epsilon-greedily with the
`Policy`, builds n-step chunks (`NStepBuilder`) and episode results (`episode_results`, from the
env's own per-episode totals). The process shell (`ActorShell`, run by `run_actor`) wires it to the
run: chunks go to `ChunkSender` (acked, resent, backpressure; over the replay's insert network, one
hop, when `replay.insert_endpoint` is set and the run has logins: `common/trust.py`), weights come
from `WeightsFollower` (decoded off the simulation's path, applied between steps), the run's phase from `PhaseFollower`
(actors/phase.py), and it publishes

- `episodes/<actor_id>`: `Episodes`, batched every `EPISODES_PERIOD_S` or `EPISODES_BATCH` results (BLOCK);
- `actors/<actor_id>/stats`: `ActorStats` about once a second;
- liveliness token `alive/actor/<actor_id>/<zid>` (the learner restarts an actor whose token disappears;
  the replay takes chunks only from the incarnations such tokens announce).

With `replay.prioritized` each chunk carries its transitions' absolute TD errors under the actor's
network (actors/priority.py: Ape-X's initial priorities).

It stops on SIGINT/SIGTERM or a `control/stop` message: flush the sender briefly, close the session.

Phases: the learner announces each phase of the run (`wire.Phase`: stage, reward overrides, seed).
On one with another index the actor sends what the old phase produced (episode results, finished
transitions), then plays on a new env batch for the phase's stage and rewards, seeded as
`phase_seed` says, with a fresh n-step builder; its session, sender, weights,
epsilon and counters carry on. Its episode results carry the phase index, so the learner can tell
the phases apart.

Exploration: epsilon comes with every `Weights` message (the learner owns the schedule, so it survives
a learner restart); before the first weights it is `actor.epsilon_start`. With `actor.apex_epsilon`
the actor uses its fixed Ape-X epsilon `apex_epsilons(num_actors)[index]` instead.

Identity: `actor_id` (`actor-<index>`) names the keys and the liveliness token and stays the same
across restarts; the incarnation is the session's zenoh id, named by the token and by every chunk,
so that the replay's (actor, incarnation, seq) dedup never mistakes a restarted actor's new chunks,
whose seq starts at 0 again, for duplicates of its previous life's.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
import zenoh

from actors.nstep import NStepBuilder
from actors.phase import PhaseFollower
from actors.priority import td_priorities
from actors.sender import ChunkSender
from actors.weights import WeightsFollower, max_versions_per_s
from common import wire
from common.arena.observation import arena_layout
from common.config import Config, ConfigError
from common.holders import TokenHolders
from common.keys import Keys
from common.policy import Policy, apex_epsilons
from common.transport import close_session, open_insert_session, open_run_session, undeclare

log = logging.getLogger(__name__)

EPISODES_PERIOD_S = 0.5
EPISODES_BATCH = 32
STATS_PERIOD_S = 1.0
PROGRESS_PERIOD_S = 10.0
FLUSH_TIMEOUT_S = 2.0


def actor_name(index: int) -> str:
    """The stable id of actor `index`: keys, liveliness token, episode and stats messages."""
    return f"actor-{index}"


def env_seed(seed: int, actor_index: int) -> int:
    """A distinct base seed for each actor's env batch (env i then gets base + i)."""
    return int(np.random.SeedSequence([int(seed), int(actor_index)]).generate_state(1, np.uint32)[0])


def phase_config(config: Config, phase: wire.Phase) -> Config:
    """`config` for playing `phase`: its stage, and its reward values in place of the config's."""
    return dataclasses.replace(config, arena=dataclasses.replace(config.arena, stage=phase.stage),
                               rewards=dataclasses.replace(config.rewards, **phase.rewards))


def phase_seed(seed: int, phase: wire.Phase, config: Config) -> int:
    """The seed in `phase` of an actor started with `seed`: moved by as much as the phase's seed lies
    from the run's (`learner.seed`).

    The learner's supervisor starts actor i with `learner.seed + 1000 i + 100000 restarts`
    (learner/supervisor.py), so in a phase seeded `learner.seed + 17 k` (learner/schedule.py) the actor
    plays with `learner.seed + 17 k + 1000 i + 100000 restarts`, as an actor process started for that
    phase would.
    """
    return max(0, int(seed) + phase.seed - config.learner.seed)


def episode_results(infos: dict, done: np.ndarray, actor: str, stage: str, weights_version: int, phase: int = 0
                    ) -> list[wire.EpisodeResult]:
    """The `wire.EpisodeResult` of every env whose episode ended this step, from `VectorArena`'s infos
    (its per-episode totals and the events of the last step)."""
    events = infos["events"]
    return [
        wire.EpisodeResult(
            actor=actor, env=e, episode_return=float(infos["episode_return"][e]),
            length=int(infos["episode_length"][e]), success=bool(events["goal"][e]),
            collisions=int(infos["episode_collisions"][e]), timeout=bool(events["timeout"][e]),
            human_violations=int(infos["episode_human_violations"][e]),
            robot_violations=int(infos["episode_robot_violations"][e]), weights_version=int(weights_version),
            stage=stage, phase=phase,
        )
        for e in np.flatnonzero(done).tolist()
    ]


class ActorLoop:
    """The simulation side of an actor: no network here.

    `step()` acts on the current observations, steps every env once and returns the (env, chunk)
    pairs and episode results that step completed. `epsilon` may be changed between steps. With `view` (an
    `ArenaView`, `--view`) env 0 is logged after each step (rate-limited inside the view); without it
    a step costs one `is None` check more.
    """

    def __init__(self, env, policy: Policy, builder: NStepBuilder, rng: np.random.Generator, epsilon: float,
                 actor: str, stage: str, phase: int = -1):
        self.actor = actor
        self.policy = policy
        self.epsilon = float(epsilon)
        self.env_steps = 0
        self.view = None  # an ArenaView of env 0, set by run_actor with --view
        self.view_episode = 0
        self.restart(env, builder, rng, stage, phase)

    def restart(self, env, builder: NStepBuilder, rng: np.random.Generator, stage: str, phase: int) -> None:
        """Play on a new env batch (a new phase of the run); policy, epsilon, counters and view carry on."""
        self.env = env
        self.builder = builder
        self.stage = stage  # named in every episode result
        self.rng = rng
        self.phase = phase  # the run's phase index being played; -1 = the config's own, none announced
        self.obs, _ = env.reset()

    def step(self) -> tuple[list[tuple[int, wire.Chunk]], list[wire.EpisodeResult]]:
        obs = self.obs
        actions = self.policy.act(obs, self.epsilon, self.rng)
        next_obs, rewards, terminated, truncated, infos = self.env.step(actions)
        chunks = self.builder.add(obs, actions, rewards, terminated, truncated, next_obs, infos.get("final_obs"))
        done = np.logical_or(terminated, truncated)
        results = (episode_results(infos, done, self.actor, self.stage, self.policy.version, max(self.phase, 0))
                   if done.any() else [])
        if self.view is not None:
            self._log_view(next_obs, actions, rewards, done, infos.get("events", {}))
        self.obs = next_obs
        self.env_steps += len(actions)
        return chunks, results

    def _log_view(self, next_obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, done: np.ndarray,
                  events: dict) -> None:
        """Env 0 into the view. After an auto-reset the world is already the next episode's, so the
        finished episode's last reward goes into its end event rather than into the new return."""
        reward = float(rewards[0])
        if done[0]:
            outcome = next((name for name in ("goal", "collision", "timeout") if name in events and events[name][0]),
                           "end")
            self.view.log_event(f"episode {self.view_episode}: {outcome}, return "
                                f"{self.view.episode_return + reward:.2f}")
            self.view_episode += 1
            reward = None
        self.view.maybe_log(lambda: self.env.snapshot(0), step=self.env_steps,
                            ranges=next_obs[0, self.env.layout.ranges], action=int(actions[0]), reward=reward,
                            episode=self.view_episode)


def build_loop(config: Config, actor_id: str, seed: int, actor_index: int = 0, phase: int = -1) -> ActorLoop:
    """The env batch, policy and n-step builder of one actor, playing `config`."""
    policy = Policy(arena_layout(config.arena),
                    config.network)
    return ActorLoop(policy=policy, epsilon=config.actor.epsilon_start, actor=actor_id, phase=phase,
                     **_phase_parts(config, seed, actor_index))


def _phase_parts(config: Config, seed: int, actor_index: int) -> dict:
    """What a phase renews: the env batch (seeded from `seed`), n-step builder, rng and stage."""
    from common.arena.vector import VectorArena  # the simulator is heavy to import; only actors need it

    a = config.actor
    env = VectorArena(config, a.num_envs, seed=env_seed(seed, actor_index))
    return {
        "env": env,
        "builder": NStepBuilder(a.num_envs, a.n_step, config.learner.discount, a.chunk_size, env.layout.size),
        "rng": np.random.default_rng(np.random.SeedSequence([int(seed), int(actor_index), 1])),
        "stage": config.arena.stage,
    }


def switch_phase(loop: ActorLoop, config: Config, phase: wire.Phase, seed: int, actor_index: int) -> Config:
    """Play `phase` from now on (`config` is the run's, `seed` the actor's own); returns the phase's config.

    Raises ConfigError, leaving `loop` as it was, when the phase cannot be played with this actor's
    network (another observation layout) or its rewards make an invalid arena.
    """
    played = phase_config(config, phase)
    layout = arena_layout(config.arena, phase.stage)
    if layout != loop.env.layout:
        raise ConfigError(f"phase {phase.index} ({phase.stage}) needs layout {layout.name}, this actor's network "
                          f"is {loop.env.layout.name}")
    loop.restart(**_phase_parts(played, phase_seed(seed, phase, config), actor_index), phase=phase.index)
    return played


@dataclass
class ActorResult:
    """What `run_actor` reports when it returns."""

    env_steps: int
    episodes: int
    chunks_sent: int
    chunks_acked: int
    unacked_at_exit: int
    weights_version: int
    weights_rejected: int
    phase: int = -1
    phases_rejected: int = 0


def run_actor(config: Config, actor_index: int, num_actors: int, *, seed: int, stop: threading.Event,
              actor_id: str | None = None, max_env_steps: int = 0, view_recording=None) -> ActorResult:
    """Run one actor until `stop` is set, a `control/stop` arrives or `max_env_steps` (0 = no limit).

    `config.zenoh.run_id` must be set. The zenoh session is opened here and closed on every path.
    It plays the run's current phase (asked from the learner at start, `control/phase`) or, without
    one, `config` as it is, and switches phase without restarting when the learner announces one.
    `view_recording` (a Rerun stream, `common.view.ViewSession.recording`) shows env 0 live; the caller
    owns and closes it.
    """
    torch.set_num_threads(max(1, config.actor.torch_threads))
    keys = Keys(config.zenoh.namespace, config.zenoh.run_id)
    actor_id = actor_id or actor_name(actor_index)
    session = open_run_session(config.zenoh, "actor")
    insert_session = shell = None
    try:
        if config.zenoh.auth and config.replay.insert_endpoint:  # chunks one hop, straight to the replay
            insert_session = open_insert_session(config.zenoh, "actor", config.replay.insert_endpoint)
        shell = ActorShell(config, session, keys, actor_id, actor_index, num_actors, seed, stop,
                           insert_session=insert_session)
        if view_recording is not None:
            from common.view import ArenaView  # rerun is imported only when a view is asked for

            shell.loop.view = ArenaView(view_recording, config.view, config.rewards, range_max=config.arena.range_max,
                                        laser_offset_x=config.arena.laser_offset_x)
        episodes = shell.run(max_env_steps)
        left = shell.sender.close(FLUSH_TIMEOUT_S)
        c = shell.sender.counters()
        return ActorResult(shell.loop.env_steps, episodes, c.sent, c.acked, left, shell.loop.policy.version,
                           shell.follower.rejected_total, shell.loop.phase, shell.phases.rejected_total)
    finally:
        if shell is not None:
            shell.close()
        close_session(insert_session)
        close_session(session)


class ActorShell:
    """One actor's zenoh side around its `ActorLoop`: chunks out, weights and phases in, reports out.

    Publishes `episodes/<actor_id>` (batched every `EPISODES_PERIOD_S` or `EPISODES_BATCH` results,
    BLOCK), `actors/<actor_id>/stats` about once a second, and holds the liveliness token.
    """

    def __init__(self, config: Config, session: zenoh.Session, keys: Keys, actor_id: str, actor_index: int,
                 num_actors: int, seed: int, stop: threading.Event, *, insert_session: zenoh.Session | None = None):
        self.config = config
        self.session = session
        self.keys = keys
        self.run_id = run = config.zenoh.run_id
        self.actor_id = actor_id
        self.actor_index = actor_index
        self.seed = seed
        self.stop = stop
        self.control_rejected = 0
        self.sender = self.follower = self.token = self.episodes_pub = self.control_sub = self.replay_holders = None
        self.phases = PhaseFollower(session, keys, run)
        phase = self.phases.poll()
        played = phase_config(config, phase) if phase is not None else config
        self.loop = build_loop(played, actor_id, phase_seed(seed, phase, config) if phase is not None else seed,
                               actor_index, phase.index if phase is not None else -1)
        a = config.actor
        self.apex_eps = (float(apex_epsilons(num_actors, a.apex_alpha, a.apex_base)[actor_index])
                         if a.apex_epsilon else None)
        if self.apex_eps is not None:
            self.loop.epsilon = self.apex_eps
        incarnation = str(session.zid())
        log.info("actor %s (incarnation %s): %d envs, layout %s, seed %d, epsilon %s", actor_id, incarnation,
                 a.num_envs, self.loop.env.layout.name, seed,
                 f"{self.apex_eps:.4f} (Ape-X)" if self.apex_eps is not None else "from the learner")
        self._log_phase(played)
        self.control_sub = session.declare_subscriber(keys.control, self._on_control)
        self.token = session.liveliness().declare_token(keys.alive("actor", actor_id, incarnation))
        self.episodes_pub = session.declare_publisher(keys.episodes(actor_id),
                                                      congestion_control=zenoh.CongestionControl.BLOCK)
        self.replay_holders = TokenHolders(session, keys, "replay", "0")
        self.sender = ChunkSender(session, keys.replay_insert, run, actor_id, a.ack_timeout_s,
                                  a.max_unacked_chunks, replay=self.replay_holders, via=insert_session)
        shapes = {name: tuple(t.shape) for name, t in self.loop.policy.net.state_dict().items()}
        self.follower = WeightsFollower(session, keys, run, self.loop.env.layout, expected_shapes=shapes,
                                        hidden=list(config.network.hidden), versions_per_s=max_versions_per_s(config))
        self.pending_results: list[wire.EpisodeResult] = []
        self.recent = deque(maxlen=100)  # (success, return) of the latest episodes, for the progress line
        self.total_episodes = 0

    def _on_control(self, sample: zenoh.Sample) -> None:
        # A zenoh callback: decode the tiny message and set the event, nothing else.
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.Control, self.run_id)
        except wire.WireError as e:
            self.control_rejected += 1
            if self.control_rejected <= 10 or self.control_rejected % 1000 == 0:
                log.warning("control message rejected (%d so far): %s", self.control_rejected, e)
            return
        if msg.command == "stop":
            log.info("control/stop received")
            self.stop.set()

    def _log_phase(self, played: Config) -> None:
        log.info("%s plays phase %d: stage %s, human-violation penalty %g, human linger %g", self.actor_id,
                 self.loop.phase, played.arena.stage, played.rewards.human_violation, played.rewards.human_linger)

    def run(self, max_env_steps: int) -> int:
        """The actor's main loop; returns the number of episodes finished."""
        loop = self.loop
        start = last_stats = last_progress = self.last_episodes = time.monotonic()
        steps_at_stats = 0
        self.rate = 0.0
        while not self.stop.is_set():
            self._take_weights()
            self._take_phase()
            chunks, results = loop.step()
            for _env, c in chunks:
                if self._submit(c, abort=self.stop) is None:
                    break  # stopping while blocked on backpressure
            if results:
                self.pending_results += results
                self.total_episodes += len(results)
                self.recent.extend((r.success, r.episode_return) for r in results)
            now = time.monotonic()
            if self.pending_results and (len(self.pending_results) >= EPISODES_BATCH
                                         or now - self.last_episodes >= EPISODES_PERIOD_S):
                self._publish_episodes(now)
            if now - last_stats >= STATS_PERIOD_S:
                self.rate = (loop.env_steps - steps_at_stats) / (now - last_stats)
                steps_at_stats, last_stats = loop.env_steps, now
                self._publish_stats()
            if now - last_progress >= PROGRESS_PERIOD_S:
                last_progress = now
                self._log_progress()
            if max_env_steps and loop.env_steps >= max_env_steps:
                break
        self._publish_episodes(time.monotonic())
        # Completed transitions not yet in a full chunk go out as shorter chunks, as far as the
        # backpressure allows without waiting (the pending ones, < n per env, are lost with the process).
        for _env, c in loop.builder.flush():
            if self.sender.counters().unacked >= self.sender.max_unacked or self._submit(c) is None:
                break
        log.info("%s stops after %d env steps in %.1f s, %d episodes", self.actor_id, loop.env_steps,
                 time.monotonic() - start, self.total_episodes)
        return self.total_episodes

    def _submit(self, chunk: wire.Chunk, abort: threading.Event | None = None) -> int | None:
        """Hand `chunk` to the sender (see `ChunkSender.submit`), with its initial priorities when the
        replay is prioritized (actors/priority.py)."""
        if self.config.replay.prioritized:
            chunk.priority = td_priorities(self.loop.policy, chunk)
        return self.sender.submit(chunk, self.loop.policy.version, abort=abort)

    def _take_weights(self) -> None:
        w = self.follower.poll()
        if w is None:
            return
        try:
            self.loop.policy.load_weights(w.state, w.version)
            if self.apex_eps is None:
                self.loop.epsilon = w.epsilon
        except ValueError as e:  # the follower checked names and shapes; this is the last line of defence
            log.warning("weights version %d not applied: %s", w.version, e)

    def _take_phase(self) -> None:
        """A newly announced phase: send what the old one produced, then play the new one."""
        phase = self.phases.poll()
        if phase is None or phase.index == self.loop.phase:
            return
        self._publish_episodes(time.monotonic())
        for _env, c in self.loop.builder.flush():  # the finished transitions of the old phase; the rest end here
            if self._submit(c, abort=self.stop) is None:
                return  # stopping while blocked on backpressure
        try:
            played = switch_phase(self.loop, self.config, phase, self.seed, self.actor_index)
        except (ConfigError, ValueError) as e:
            self.phases.reject("unplayable", f"phase {phase.index} not played: {e}")
            return
        self._log_phase(played)

    def _publish_episodes(self, now: float) -> None:
        if self.pending_results:
            self.episodes_pub.put(wire.encode(wire.Episodes(self.actor_id, self.pending_results), self.run_id))
            self.pending_results = []
        self.last_episodes = now

    def _publish_stats(self) -> None:
        c = self.sender.counters()
        stats = wire.ActorStats(self.actor_id, self.loop.env_steps, self.rate, self.loop.policy.version, c.sent,
                                c.acked, c.resent, c.unacked, c.rejected)
        self.session.put(self.keys.actor_stats(self.actor_id), wire.encode(stats, self.run_id))

    def _log_progress(self) -> None:
        c = self.sender.counters()
        recent = self.recent
        success = np.mean([s for s, _ in recent]) if recent else float("nan")
        mean_return = np.mean([r for _, r in recent]) if recent else float("nan")
        log.info("%s: %d steps (%.0f/s), %d episodes (success %.2f, return %.1f over the last %d), phase %d, "
                 "weights v%d, epsilon %.3f, chunks sent %d acked %d resent %d unacked %d rejected %d, held %.1f s",
                 self.actor_id, self.loop.env_steps, self.rate, self.total_episodes, success, mean_return,
                 len(recent), self.loop.phase, self.loop.policy.version, self.loop.epsilon, c.sent, c.acked,
                 c.resent, c.unacked, c.rejected, c.held_s)

    def close(self) -> None:
        """Stop the sender and followers and undeclare everything (before the session closes)."""
        if self.sender is not None:
            self.sender.close(0.0)
        if self.replay_holders is not None:
            self.replay_holders.close()
        if self.follower is not None:
            self.follower.close()
        self.phases.close()
        undeclare(self.control_sub, self.episodes_pub, self.token)
