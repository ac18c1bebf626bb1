"""One actor process: a batch of arenas stepped with the shared policy, feeding the replay service.

The core (`ActorLoop`) knows nothing about zenoh: it steps the `VectorArena` epsilon-greedily with the
`Policy`, builds n-step chunks (`NStepBuilder`) and episode results (`episode_results`). The process
shell (`run_actor`) wires it to the run: chunks go to `ChunkSender` (acked, resent, backpressure),
weights come from `WeightsFollower` (decoded off the simulation's path, applied between steps), and
it publishes

- `episodes/<actor_id>`: `Episodes`, batched every `EPISODES_PERIOD_S` or `EPISODES_BATCH` results (BLOCK);
- `actors/<actor_id>/stats`: `ActorStats` about once a second;
- liveliness token `alive/actor/<actor_id>` (the learner restarts an actor whose token disappears),

and stops on SIGINT/SIGTERM or a `control/stop` message: flush the sender briefly, close the session.

Exploration: epsilon comes with every `Weights` message (the learner owns the schedule, so it survives
a learner restart); before the first weights it is `actor.epsilon_start`. With `actor.apex_epsilon`
the actor uses its fixed Ape-X epsilon `apex_epsilons(num_actors)[index]` instead.

Identity: `actor_id` (`actor-<index>`) names the keys and the liveliness token and stays the same
across restarts; chunks carry `<actor_id>.<incarnation>` (random per process start) so that the
replay's (actor, seq) dedup never mistakes a restarted actor's new chunks, whose seq starts at 0 again,
for duplicates of its previous life's.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
import zenoh

from actors.nstep import ChunkPayload, NStepBuilder
from actors.sender import ChunkSender
from actors.weights import WeightsFollower
from common import wire
from common.config import Config
from common.keys import Keys
from common.policy import Policy, apex_epsilons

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


def episode_results(infos: dict, done: np.ndarray, actor: str, stage: str, weights_version: int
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
            stage=stage,
        )
        for e in np.flatnonzero(done).tolist()
    ]


class ActorLoop:
    """The simulation side of an actor: no network here.

    `step()` acts on the current observations, steps every env once and returns the chunks and
    episode results that step completed. `epsilon` may be changed between steps. With `view` (an
    `ArenaView`, `--view`) env 0 is logged after each step (rate-limited inside the view); without it
    a step costs one `is None` check more.
    """

    def __init__(self, env, policy: Policy, builder: NStepBuilder, rng: np.random.Generator, epsilon: float,
                 actor: str, stage: str):
        self.env = env
        self.policy = policy
        self.builder = builder
        self.actor = actor
        self.stage = stage  # named in every episode result
        self.rng = rng
        self.epsilon = float(epsilon)
        self.env_steps = 0
        self.obs, _ = env.reset()
        self.view = None  # an ArenaView of env 0, set by run_actor with --view
        self.view_episode = 0

    def step(self) -> tuple[list[ChunkPayload], list[wire.EpisodeResult]]:
        obs = self.obs
        actions = self.policy.act(obs, self.epsilon, self.rng)
        next_obs, rewards, terminated, truncated, infos = self.env.step(actions)
        chunks = self.builder.add(obs, actions, rewards, terminated, truncated, next_obs, infos.get("final_obs"))
        done = np.logical_or(terminated, truncated)
        results = episode_results(infos, done, self.actor, self.stage, self.policy.version) if done.any() else []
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


def build_loop(config: Config, actor_id: str, seed: int, actor_index: int = 0) -> ActorLoop:
    """The env batch, policy and n-step builder of one actor."""
    from common.arena.vector import VectorArena  # the simulator is heavy to import; only actors need it

    a = config.actor
    env = VectorArena(config, a.num_envs, seed=env_seed(seed, actor_index))
    policy = Policy(env.layout, config.network)
    builder = NStepBuilder(a.num_envs, a.n_step, config.learner.discount, a.chunk_size, env.layout.size)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(actor_index), 1]))
    return ActorLoop(env, policy, builder, rng, a.epsilon_start, actor_id, config.arena.stage)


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


def run_actor(config: Config, actor_index: int, num_actors: int, *, seed: int, stop: threading.Event,
              actor_id: str | None = None, max_env_steps: int = 0, view_recording=None) -> ActorResult:
    """Run one actor until `stop` is set, a `control/stop` arrives or `max_env_steps` (0 = no limit).

    `config.zenoh.run_id` must be set. The zenoh session is opened here and closed on every path.
    `view_recording` (a Rerun stream, `common.view.ViewSession.recording`) shows env 0 live; the caller
    owns and closes it.
    """
    from common.transport import close_session, open_session

    torch.set_num_threads(max(1, config.actor.torch_threads))
    run = config.zenoh.run_id
    keys = Keys(config.zenoh.namespace, run)
    actor_id = actor_id or actor_name(actor_index)
    chunk_actor = f"{actor_id}.{secrets.token_hex(4)}"
    loop = build_loop(config, actor_id, seed, actor_index)
    if view_recording is not None:
        from common.view import ArenaView  # rerun is imported only when a view is asked for

        loop.view = ArenaView(view_recording, config.view, config.rewards, range_max=config.arena.range_max)
    a = config.actor
    apex_eps = float(apex_epsilons(num_actors, a.apex_alpha, a.apex_base)[actor_index]) if a.apex_epsilon else None
    if apex_eps is not None:
        loop.epsilon = apex_eps
    log.info("actor %s (chunks as %s): %d envs, stage %s, layout %s, seed %d, epsilon %s, human-violation "
             "penalty %g", actor_id, chunk_actor, a.num_envs, config.arena.stage, loop.env.layout.name, seed,
             f"{apex_eps:.4f} (Ape-X)" if apex_eps is not None else "from the learner", config.rewards.human_violation)

    session = open_session(config.zenoh)
    sender = follower = token = None
    episodes_pub = control_sub = None
    try:
        control_rejected = [0]

        def on_control(sample: zenoh.Sample) -> None:
            # A zenoh callback: decode the tiny message and set the event, nothing else.
            try:
                msg = wire.decode(sample.payload.to_bytes(), wire.Control, run)
            except wire.WireError as e:
                control_rejected[0] += 1
                if control_rejected[0] <= 10 or control_rejected[0] % 1000 == 0:
                    log.warning("control message rejected (%d so far): %s", control_rejected[0], e)
                return
            if msg.command == "stop":
                log.info("control/stop received")
                stop.set()

        control_sub = session.declare_subscriber(keys.control, on_control)
        token = session.liveliness().declare_token(keys.alive("actor", actor_id))
        episodes_pub = session.declare_publisher(keys.episodes(actor_id),
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
        sender = ChunkSender(session, keys.replay_insert, run, chunk_actor, a.ack_timeout_s, a.max_unacked_chunks)
        shapes = {name: tuple(t.shape) for name, t in loop.policy.net.state_dict().items()}
        follower = WeightsFollower(session, keys, run, loop.env.layout, expected_shapes=shapes,
                                   hidden=list(config.network.hidden))
        episodes = _run(loop, sender, follower, session, keys, run, actor_id, episodes_pub, stop, apex_eps,
                        max_env_steps)
        left = sender.close(FLUSH_TIMEOUT_S)
        c = sender.counters()
        return ActorResult(loop.env_steps, episodes, c.sent, c.acked, left, loop.policy.version,
                           follower.rejected_total)
    finally:
        if sender is not None:
            sender.close(0.0)
        if follower is not None:
            follower.close()
        for thing in (control_sub, episodes_pub, token):
            if thing is not None:
                try:
                    thing.undeclare()
                except Exception as e:  # already gone with a closing session
                    log.debug("undeclare: %s", e)
        close_session(session)


def _run(loop: ActorLoop, sender: ChunkSender, follower: WeightsFollower, session: zenoh.Session, keys: Keys,
         run: str, actor_id: str, episodes_pub, stop: threading.Event, apex_eps: float | None,
         max_env_steps: int) -> int:
    """The actor's main loop; returns the number of episodes finished."""
    stats_key = keys.actor_stats(actor_id)
    pending_results: list[wire.EpisodeResult] = []
    recent = deque(maxlen=100)  # (success, return) of the latest episodes, for the progress line
    total_episodes = 0
    bad_weights = 0
    start = last_episodes = last_stats = last_progress = time.monotonic()
    steps_at_stats = 0
    rate = 0.0
    while not stop.is_set():
        w = follower.poll()
        if w is not None:
            try:
                loop.policy.load_weights(w.state, w.version)
                if apex_eps is None:
                    loop.epsilon = w.epsilon
            except ValueError as e:  # the follower checked names and shapes; this is the last line of defence
                bad_weights += 1
                log.warning("weights version %d not applied: %s", w.version, e)

        chunks, results = loop.step()
        for c in chunks:
            if sender.submit(c, loop.policy.version, abort=stop) is None:
                break  # stopping while blocked on backpressure
        if results:
            pending_results += results
            total_episodes += len(results)
            recent.extend((r.success, r.episode_return) for r in results)

        now = time.monotonic()
        if pending_results and (len(pending_results) >= EPISODES_BATCH or now - last_episodes >= EPISODES_PERIOD_S):
            episodes_pub.put(wire.encode(wire.Episodes(actor_id, pending_results), run))
            pending_results = []
            last_episodes = now
        if now - last_stats >= STATS_PERIOD_S:
            rate = (loop.env_steps - steps_at_stats) / (now - last_stats)
            steps_at_stats, last_stats = loop.env_steps, now
            c = sender.counters()
            stats = wire.ActorStats(actor_id, loop.env_steps, rate, loop.policy.version, c.sent, c.acked, c.resent,
                                    c.unacked, c.rejected)
            session.put(stats_key, wire.encode(stats, run))
        if now - last_progress >= PROGRESS_PERIOD_S:
            last_progress = now
            c = sender.counters()
            success = np.mean([s for s, _ in recent]) if recent else float("nan")
            mean_return = np.mean([r for _, r in recent]) if recent else float("nan")
            log.info("%s: %d steps (%.0f/s), %d episodes (success %.2f, return %.1f over the last %d), "
                     "weights v%d, epsilon %.3f, chunks sent %d acked %d resent %d unacked %d rejected %d",
                     actor_id, loop.env_steps, rate, total_episodes, success, mean_return, len(recent),
                     loop.policy.version, loop.epsilon, c.sent, c.acked, c.resent, c.unacked, c.rejected)
        if max_env_steps and loop.env_steps >= max_env_steps:
            break
    if pending_results:
        episodes_pub.put(wire.encode(wire.Episodes(actor_id, pending_results), run))
    # Completed transitions not yet in a full chunk go out as shorter chunks, as far as the
    # backpressure allows without waiting (the pending ones, < n per env, are lost with the process).
    for c in loop.builder.flush():
        if sender.counters().unacked >= sender.max_unacked or sender.submit(c, loop.policy.version) is None:
            break
    log.info("%s stops after %d env steps in %.1f s, %d episodes", actor_id, loop.env_steps,
             time.monotonic() - start, total_episodes)
    return total_episodes
