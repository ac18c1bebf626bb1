"""NStepBuilder on hand-made sequences and against a direct per-episode computation."""

from __future__ import annotations

import numpy as np
import pytest

from actors.nstep import NStepBuilder
from common.wire import Chunk

GAMMA = 0.9


def obs_of(env: int, label: float, d: int = 3) -> np.ndarray:
    """An observation that names itself: [env, label, 0...]."""
    o = np.zeros(d, dtype=np.float32)
    o[0] = env
    o[1] = label
    return o


def run_single_env(builder: NStepBuilder, steps: list[tuple[float, float, bool, bool]]) -> list[Chunk]:
    """Drive env 0 through `steps` = (label of next obs, reward, terminated, truncated).

    Observation labels: the first obs is 0; each step's next obs is given; at a done step the new
    episode's first obs gets `label` and the finished episode's final obs gets `label + 0.5`.
    """
    chunks = []
    obs = obs_of(0, 0.0)[None]
    for i, (label, reward, term, trunc) in enumerate(steps):
        next_obs = obs_of(0, label)[None]
        final = obs_of(0, label + 0.5)[None] if (term or trunc) else None
        chunks += [c for _, c in builder.add(obs, np.array([i % 7]), np.array([reward]), np.array([term]),
                                             np.array([trunc]), next_obs, final)]
        obs = next_obs
    return chunks


def transitions(chunks: list[Chunk]) -> list[tuple[float, float, float, float, int]]:
    """(obs label, next obs label, reward, discount, action) of every transition, in order."""
    out = []
    for c in chunks:
        for j in range(len(c.action)):
            out.append((float(c.obs[c.obs_index[j], 1]), float(c.obs[c.next_obs_index[j], 1]),
                        float(c.reward[j]), float(c.discount[j]), int(c.action[j])))
    return out


def test_one_step_transitions():
    b = NStepBuilder(1, n=1, discount=GAMMA, chunk_size=3, obs_size=3)
    chunks = run_single_env(b, [(1, 1.0, False, False), (2, 2.0, False, False), (3, 3.0, False, False)])
    assert len(chunks) == 1
    got = transitions(chunks)
    assert got == [(0, 1, 1.0, pytest.approx(GAMMA), 0), (1, 2, 2.0, pytest.approx(GAMMA), 1),
                   (2, 3, 3.0, pytest.approx(GAMMA), 2)]
    # Each observation once: 3 transitions over 4 distinct observations.
    assert chunks[0].obs.shape == (4, 3)


def test_two_step_returns_and_termination_mask():
    b = NStepBuilder(1, n=2, discount=GAMMA, chunk_size=4, obs_size=3)
    # Episode: s0 -r1-> s1 -r2-> s2 -r3-> terminal (final obs 10.5); new episode starts at obs 10.
    chunks = run_single_env(b, [(1, 1.0, False, False), (2, 2.0, False, False), (10, 3.0, True, False),
                                (11, 4.0, False, False), (12, 5.0, False, False)])
    assert len(chunks) == 1
    got = transitions(chunks)
    assert got[0] == (0, 2, pytest.approx(1 + GAMMA * 2), pytest.approx(GAMMA**2), 0)
    # s1: two steps to the terminal: discount 0, next obs the final one.
    assert got[1] == (1, 10.5, pytest.approx(2 + GAMMA * 3), 0.0, 1)
    # s2: one step to the terminal.
    assert got[2] == (2, 10.5, pytest.approx(3.0), 0.0, 2)
    # New episode: the reward before the reset does not leak in.
    assert got[3] == (10, 12, pytest.approx(4 + GAMMA * 5), pytest.approx(GAMMA**2), 3)


def test_truncation_bootstraps_from_final_obs():
    b = NStepBuilder(1, n=3, discount=GAMMA, chunk_size=3, obs_size=3)
    chunks = run_single_env(b, [(1, 1.0, False, False), (2, 1.0, False, False), (20, 1.0, False, True)])
    got = transitions(chunks)
    assert got[0] == (0, 20.5, pytest.approx(1 + GAMMA + GAMMA**2), pytest.approx(GAMMA**3), 0)
    assert got[1] == (1, 20.5, pytest.approx(1 + GAMMA), pytest.approx(GAMMA**2), 1)
    assert got[2] == (2, 20.5, pytest.approx(1.0), pytest.approx(GAMMA), 2)


def test_episode_boundary_inside_chunk_stores_final_and_first_obs():
    b = NStepBuilder(1, n=1, discount=GAMMA, chunk_size=4, obs_size=3)
    chunks = run_single_env(b, [(1, 0.0, False, False), (7, 0.0, True, False),
                                (8, 0.0, False, False), (9, 0.0, False, False)])
    (c,) = chunks
    labels = sorted(c.obs[:, 1].tolist())
    assert labels == [0, 1, 7, 7.5, 8, 9]  # final obs 7.5 and new first obs 7 both stored, once
    assert transitions(chunks)[1][:2] == (1, 7.5)
    assert transitions(chunks)[2][:2] == (7, 8)


def test_pending_transitions_carry_into_next_chunk():
    b = NStepBuilder(1, n=3, discount=GAMMA, chunk_size=2, obs_size=3)
    chunks = run_single_env(b, [(i + 1, float(i), False, False) for i in range(8)])
    got = transitions(chunks)
    assert [g[0] for g in got] == [0, 1, 2, 3, 4, 5]
    assert all(g[1] == g[0] + 3 for g in got)
    for c in chunks:
        assert c.obs.shape[0] == len(c.action) + 3  # M = K + n here: no row repeated
        assert len(set(c.obs[:, 1].tolist())) == c.obs.shape[0]


def reference(episodes, n, gamma):
    """Direct n-step computation from whole episodes: (obs labels, rewards, terminated)."""
    out = []
    for labels, rewards, terminated in episodes:
        T = len(rewards)
        for t in range(T):
            k = min(n, T - t)
            r = sum(gamma**j * rewards[t + j] for j in range(k))
            disc = 0.0 if (terminated and t + k == T) else gamma**k
            out.append((labels[t], labels[t + k], r, disc))
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_random_vector_steps_match_reference(n):
    rng = np.random.default_rng(n)
    num_envs, d, chunk_size, steps = 4, 3, 7, 300
    b = NStepBuilder(num_envs, n=n, discount=GAMMA, chunk_size=chunk_size, obs_size=d)
    label = 0.0
    obs = np.stack([obs_of(e, label + e * 1e4, d) for e in range(num_envs)])
    episodes = {e: [] for e in range(num_envs)}  # finished episodes
    current = {e: ([float(obs[e, 1])], [], None) for e in range(num_envs)}
    chunks = []
    for _ in range(steps):
        actions = rng.integers(0, 7, num_envs)
        rewards = rng.normal(size=num_envs).astype(np.float32)
        ends = rng.random(num_envs)
        term, trunc = ends < 0.08, (ends >= 0.08) & (ends < 0.12)
        label += 1
        next_obs = np.stack([obs_of(e, label + e * 1e4, d) for e in range(num_envs)])
        final = np.stack([obs_of(e, label + 0.5 + e * 1e4, d) for e in range(num_envs)])
        chunks += b.add(obs, actions, rewards, term, trunc, next_obs, final)
        for e in range(num_envs):
            labels, rs, _ = current[e]
            rs.append(float(rewards[e]))
            if term[e] or trunc[e]:
                labels.append(float(final[e, 1]))
                episodes[e].append((labels, rs, bool(term[e])))
                current[e] = ([float(next_obs[e, 1])], [], None)
            else:
                labels.append(float(next_obs[e, 1]))
        obs = next_obs
    chunks += b.flush()
    for e in range(num_envs):
        mine = [c for env, c in chunks if env == e]
        assert all(len(c.action) == chunk_size for c in mine[:-1])
        for c in mine:
            assert c.obs.dtype == np.float32 and c.obs_index.dtype == np.int32
            assert c.action.dtype == np.int64 and c.reward.dtype == np.float32
            assert np.all(c.obs[:, 0] == e)  # never spans envs
            assert len(set(c.obs[:, 1].tolist())) == c.obs.shape[0]  # each observation once
            assert 0 <= c.obs_index.min() and c.next_obs_index.max() < c.obs.shape[0]
            assert np.all(c.next_obs_index > c.obs_index)
            assert c.obs.shape[0] <= 2 * len(c.action) + n
        got = [(a, b_, r, dd) for a, b_, r, dd, _ in transitions(mine)]
        want = reference(episodes[e], n, GAMMA)
        # The unfinished episode's transitions: those complete ones are included too.
        assert len(got) >= len(want)
        for g, w in zip(got[: len(want)], want, strict=True):
            assert g[0] == w[0] and g[1] == w[1]
            assert g[2] == pytest.approx(w[2], abs=1e-5)
            assert g[3] == pytest.approx(w[3], abs=1e-6)


def test_bad_arguments_raise():
    with pytest.raises(ValueError):
        NStepBuilder(0, 2, 0.99, 64, 10)
    with pytest.raises(ValueError):
        NStepBuilder(1, 2, 1.5, 64, 10)
    b = NStepBuilder(1, 1, 0.99, 64, 3)
    with pytest.raises(ValueError):
        b.add(np.zeros((1, 3)), [0], [0.0], [True], [False], np.zeros((1, 3)), None)
