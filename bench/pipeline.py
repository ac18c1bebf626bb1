"""Benchmark of the training pipeline: actors -> replay -> learner -> actors, over real zenoh on loopback.

The network is a run's (common/trust.py): the bench's session is the learner's router with logins and
access control, the replay, actors and the weights probe log in as clients, and the chunks go over the
replay's insert network (one hop) as in `python -m learner`.

    python bench/pipeline.py [--actors 2] [--num-envs 16] [--actor-seconds 20] [--learner-seconds 15]
                             [--hidden 64,64] [--device cpu]

Prints, in order:
  1. transitions/s from the actor processes into the replay service (the replay's own insert
     counter over a window, real `python -m actors` and `python -m replay` children);
  2. learner updates/s with batches served over zenoh (`replay/sample` through the prefetcher),
     against the same learner fed from an in-process replay buffer (same storage code, same batch
     size), and their ratio (target >= 0.8). The actors are stopped first so both runs get the same
     CPU, and the replay's sample-to-insert limit is lifted so it measures transport, not the limiter;
  3. weights broadcast latency: publish on the learner -> newest version seen by an actor-side
     `actors.weights.WeightsFollower` polled like an actor does between steps, in a separate process
     (median and p99 over --weights-messages messages at 20 Hz).
The last line is one JSON object with these figures. On the shared 2-core machine figures are noisy.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch

from common import wire
from common.arena.observation import arena_layout
from common.config import load_config
from common.keys import Keys, new_run_id
from common.network import build_q_network
from common.transport import close_session, free_loopback_endpoint, open_run_session
from common.trust import make_credentials
from learner.broadcast import WeightsBroadcaster
from learner.dqn import DQNLearner, TensorBatch, default_torch_threads
from learner.sampler import BatchPrefetcher
from learner.setup import children_insert_endpoint
from learner.supervisor import Supervisor


def _overrides(args: argparse.Namespace) -> list[str]:
    return [
        f"replay.capacity={args.capacity}",
        "replay.samples_per_insert=1000000.0",  # the bench measures transport, not the rate limiter
        f"actor.num_envs={args.num_envs}",
        f"network.hidden=[{args.hidden}]",
        *args.set,
    ]


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def measure_updates(learner: DQNLearner, next_batch, seconds: float, warmup_s: float = 1.0) -> float:
    """Updates/s of `learner` fed by `next_batch()` (None = nothing ready yet) over `seconds`."""
    end_warmup = time.monotonic() + warmup_s
    while time.monotonic() < end_warmup:
        batch = next_batch()
        if batch is not None:
            learner.update(batch)
    count, start = 0, time.monotonic()
    while time.monotonic() - start < seconds:
        batch = next_batch()
        if batch is not None:
            learner.update(batch)
            count += 1
    return count / (time.monotonic() - start)


def _fill_in_process_buffer(directory: Path, capacity: int, obs_size: int, transitions: int, rng):
    from replay.buffer import Geometry, ReplayBuffer  # bench only: the learner never imports replay

    buffer = ReplayBuffer.create(directory, Geometry.for_capacity(capacity, obs_size))
    buffer.announce("bench", "be")  # as the replay service does on seeing an actor's token
    k = 64
    for seq in range(max(1, transitions // k)):
        obs = rng.uniform(0.1, 3.5, size=(k + 2, obs_size)).astype(np.float32)
        buffer.insert(wire.Chunk(
            actor="bench", seq=seq, weights_version=0, obs=obs,
            obs_index=np.arange(k, dtype=np.int32), next_obs_index=np.arange(2, k + 2, dtype=np.int32),
            action=rng.integers(0, 7, k).astype(np.int64), reward=rng.normal(size=k).astype(np.float32),
            discount=np.full(k, 0.99**2, np.float32), incarnation="be",
        ))  # fmt: skip
    return buffer


def _probe(zenoh_config, endpoint: str, namespace: str, run: str, layout_name: str, hidden: list[int],
           seconds: float, out):
    """Actor-side receiver in its own (spawned) process: record when each new version is seen."""
    from actors.weights import WeightsFollower

    session = open_run_session(zenoh_config, "actor", connect=[endpoint])
    seen: dict[int, float] = {}
    try:
        follower = WeightsFollower(session, Keys(namespace, run), run, layout_name, hidden=hidden,
                                   query_latest=False)
        out.put("ready")
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            w = follower.poll()
            if w is not None:
                seen[w.version] = time.time()
            time.sleep(0.0005)  # an actor polls between env steps (~1 ms apart)
        follower.close()
    finally:
        close_session(session)
        out.put(seen)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--actors", type=int, default=2)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--capacity", type=int, default=100_000)
    parser.add_argument("--actor-seconds", type=float, default=20.0)
    parser.add_argument("--learner-seconds", type=float, default=15.0)
    parser.add_argument("--weights-messages", type=int, default=100)
    parser.add_argument("--hidden", default="64,64")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override, e.g. zenoh.auth=false (a plain peer mesh, no logins)")
    return parser.parse_args(argv)


class _ReplayStatsFeed:
    """The replay service's latest `ReplayStats`, from its stats key."""

    def __init__(self, session, keys: Keys, run: str):
        self._run = run
        self._latest: wire.ReplayStats | None = None
        self._sub = session.declare_subscriber(keys.replay_stats)

    def latest(self) -> wire.ReplayStats | None:
        while (sample := self._sub.try_recv()) is not None:
            try:
                self._latest = wire.decode(sample.payload.to_bytes(), wire.ReplayStats, self._run)
            except wire.WireError:
                pass
        return self._latest

    def close(self) -> None:
        self._sub.undeclare()


def bench_actors_to_replay(args, feed: _ReplayStatsFeed, results: dict) -> None:
    """1. transitions/s into the replay service, over a window once every actor runs."""
    _wait_for(lambda: (s := feed.latest()) is not None and s.inserted > 0, 180, "first transitions in replay")
    time.sleep(2.0)  # let every actor get going (numba compile, first chunks)
    first = feed.latest()
    t0 = time.monotonic()
    time.sleep(args.actor_seconds)
    last = feed.latest()
    elapsed = time.monotonic() - t0
    results["transitions_per_s"] = round((last.inserted - first.inserted) / elapsed, 1)
    results["replay_size"] = last.size
    print(f"actors -> replay: {results['transitions_per_s']:.0f} transitions/s "
          f"({args.actors} actors x {args.num_envs} envs, replay size {last.size})", flush=True)


def bench_learner(args, config, session, keys: Keys, run: str, learner: DQNLearner, obs_size: int,
                  run_dir: Path, results: dict) -> None:
    """2. learner updates/s fed over zenoh (the prefetcher) against an in-process buffer."""
    prefetcher = BatchPrefetcher(session, keys, run, args.batch_size, config.learner.batches_per_request,
                                 config.learner.prefetch_batches, obs_size=obs_size, device=args.device).start()
    try:
        zenoh_rate = measure_updates(learner, lambda: prefetcher.get(timeout=0.5), args.learner_seconds)
    finally:
        prefetcher.stop()
    rng = np.random.default_rng(0)
    buffer = _fill_in_process_buffer(run_dir / "inproc", args.capacity, obs_size, min(args.capacity, 20_000), rng)
    device = torch.device(args.device)
    pin = device.type == "cuda"
    local_rate = measure_updates(
        learner,
        lambda: TensorBatch.from_arrays(buffer.sample(args.batch_size, rng), pin=pin).to(device, non_blocking=pin),
        args.learner_seconds,
    )
    buffer.close()
    results["updates_per_s_zenoh"] = round(zenoh_rate, 1)
    results["updates_per_s_in_process"] = round(local_rate, 1)
    results["zenoh_to_in_process_ratio"] = round(zenoh_rate / local_rate, 3) if local_rate else None
    print(f"learner: {zenoh_rate:.0f} updates/s over zenoh, {local_rate:.0f} updates/s in-process "
          f"(ratio {results['zenoh_to_in_process_ratio']})", flush=True)


def bench_weights_latency(args, config, endpoint: str, run: str, layout_name: str, learner: DQNLearner,
                          broadcaster: WeightsBroadcaster, results: dict) -> None:
    """3. publish -> newest version seen by a `WeightsFollower` in another process, at 20 Hz."""
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    seconds = args.weights_messages / 20.0 + 10.0
    probe = ctx.Process(target=_probe, args=(config.zenoh, endpoint, config.zenoh.namespace, run, layout_name,
                                             config.network.hidden, seconds, out))
    probe.start()
    if out.get(timeout=60) != "ready":
        raise RuntimeError("the weights probe did not start")
    time.sleep(1.0)  # subscription propagation
    published: dict[int, float] = {}
    sizes = []
    for version in range(1, args.weights_messages + 1):
        published[version] = time.time()
        sizes.append(broadcaster.publish(learner.net, version, 0.5, 0))
        time.sleep(0.05)
    seen = out.get(timeout=seconds + 30)
    probe.join(30)
    latencies_ms = sorted((seen[v] - published[v]) * 1000.0 for v in published if v in seen)
    if latencies_ms:
        p99 = latencies_ms[min(len(latencies_ms) - 1, int(round(0.99 * (len(latencies_ms) - 1))))]
        results["weights_latency_ms_median"] = round(statistics.median(latencies_ms), 3)
        results["weights_latency_ms_p99"] = round(p99, 3)
    results["weights_received"] = f"{len(latencies_ms)}/{len(published)}"
    results["weights_bytes"] = sizes[-1]
    print(f"weights broadcast: {results.get('weights_latency_ms_median')} ms median, "
          f"{results.get('weights_latency_ms_p99')} ms p99 publish -> actor-side poll "
          f"({results['weights_received']} versions seen, {sizes[-1]} bytes each)", flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    config = load_config(None, _overrides(args))
    default_torch_threads(args.device)
    layout = arena_layout(config.arena)
    run = new_run_id()
    keys = Keys(config.zenoh.namespace, run)
    config.zenoh.run_id = run
    endpoint = free_loopback_endpoint()
    results: dict = {"actors": args.actors, "num_envs": args.num_envs, "hidden": config.network.hidden,
                     "batch_size": args.batch_size, "device": args.device}

    with tempfile.TemporaryDirectory(prefix="arenaz-bench-") as tmp:
        run_dir = Path(tmp)
        config.zenoh.credentials = str(make_credentials(run_dir / "credentials.json").path)
        (run_dir / "config.toml").write_text(config.to_toml())
        session = open_run_session(config.zenoh, "learner", listen=[endpoint])
        supervisor = broadcaster = feed = None
        try:
            torch.manual_seed(0)
            learner = DQNLearner(build_q_network(layout, config.network), build_q_network(layout, config.network),
                                 device=args.device)
            broadcaster = WeightsBroadcaster(session, keys, run, layout.name, config.network.hidden)
            broadcaster.publish(learner.net, 0, 1.0, 0)
            feed = _ReplayStatsFeed(session, keys, run)
            supervisor = Supervisor(session, keys, run, run_dir, run_dir / "config.toml", endpoint,
                                    namespace=config.zenoh.namespace, insert_endpoint=children_insert_endpoint(config))
            supervisor.add_replay()
            supervisor.add_actors(args.actors, config.arena.stage, seed=0)
            supervisor.start()
            bench_actors_to_replay(args, feed, results)
            supervisor.stop_children("actor")  # the learner runs get the CPU the actors had
            bench_learner(args, config, session, keys, run, learner, layout.size, run_dir, results)
            bench_weights_latency(args, config, endpoint, run, layout.name, learner, broadcaster, results)
        finally:
            if feed is not None:
                feed.close()
            if supervisor is not None:
                supervisor.stop()
            if broadcaster is not None:
                broadcaster.close()
            close_session(session)
    print(json.dumps(results), flush=True)
    return 0


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    sys.exit(main())
