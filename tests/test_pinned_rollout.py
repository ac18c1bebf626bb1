"""Same seeds, same transitions: a short seeded actor rollout per stage, pinned by its hash.

The chunks an actor would send (observations, indices, actions, n-step rewards and discounts, per
env) and the episode results it would publish, from random actions (epsilon 1, so no network
arithmetic is involved) on a seeded env batch. A refactoring must leave every hash as it is; a
change that is meant to alter the simulator, the rewards or the n-step maths updates them, and says
so in its commit.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from actors.actor import build_loop
from common.config import Config

STEPS = 500
NUM_ENVS = 4

PINNED = {
    # (stage, semantic observation layout): sha256 of the rollout's chunks and episode results
    ("static", False): "b4c49cc13898229b5bc61a1a0ce664d3b4aa77f3f16c42a96afef8f742845c80",
    ("dynamic", False): "fdaedf29670af62da9ba357f10577587d361f83b9d564e4614f9919fe1e7c7f9",
    ("semantic", False): "fe97213a1fc17ca29c864fdca29847dfff6ce37c7eec5a0bbc2fa7b6f5a28a06",
    ("crowd", False): "6da42ab69c22325b41a74202f64d37f6202b01efbba6b835edb666b18e062a7e",
    ("static", True): "aa83d50890dbff9d8ba10eecc56366f2974a7b02e3eed8cf0f57fcb3ee41ba6a",
}


def _rollout_digest(stage: str, semantic_observation: bool) -> tuple[str, int, int]:
    config = Config()
    config.arena.stage = stage
    config.arena.semantic_observation = semantic_observation
    config.actor.num_envs = NUM_ENVS
    config.actor.chunk_size = 50
    loop = build_loop(config, "actor-0", seed=1234, actor_index=0)
    loop.epsilon = 1.0
    digest = hashlib.sha256()
    chunks = episodes = 0

    def add_chunk(env, chunk) -> None:
        digest.update(np.int64(env).tobytes())
        for name in ("obs", "obs_index", "next_obs_index", "action", "reward", "discount"):
            array = np.ascontiguousarray(getattr(chunk, name))
            digest.update(name.encode())
            digest.update(str(array.shape).encode())
            digest.update(array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes())

    for _ in range(STEPS):
        step_chunks, results = loop.step()
        for env, chunk in step_chunks:
            add_chunk(env, chunk)
        chunks += len(step_chunks)
        for r in results:
            digest.update(repr((r.env, round(r.episode_return, 4), r.length, r.success, r.collisions, r.timeout,
                                r.human_violations, r.robot_violations)).encode())
        episodes += len(results)
    for env, chunk in loop.builder.flush():
        add_chunk(env, chunk)
        chunks += 1
    return digest.hexdigest(), chunks, episodes


@pytest.mark.parametrize("stage,semantic_observation", sorted(PINNED))
def test_seeded_rollout_is_pinned(stage, semantic_observation):
    digest, chunks, episodes = _rollout_digest(stage, semantic_observation)
    assert chunks > NUM_ENVS and episodes > 0, "the rollout must emit chunks and finish episodes to pin anything"
    assert digest == PINNED[(stage, semantic_observation)], (
        f"the seeded {stage} rollout changed ({chunks} chunks, {episodes} episodes): {digest}")
