"""N-step transitions, built per environment and packed into chunks that store each observation once.

`NStepBuilder` is fed one vector-env step at a time and keeps, for every env, that env's contiguous
segment of observations. Transition t of an env (taken from observation s_t with action a_t) is
complete once k = min(n, steps to the episode's end) further steps are known:

    reward   = sum_{j<k} gamma^j r_{t+j}
    discount = gamma^k, or 0 if the episode TERMINATED within those k steps
    next obs = s_{t+k}; at an episode end, the episode's final observation

A truncated episode (timeout) is not terminal: it bootstraps from its final observation with
discount gamma^k. Auto-reset convention of `VectorArena.step`: at a done step `next_obs` is the new
episode's first observation and the finished one's last observation is `final_obs`.

A chunk (`common.wire.Chunk`, whose format is documented in common/wire.py) holds `chunk_size`
completed transitions of one env, each observation they reference stored once. Chunks never span
envs; they may span episodes. The builder leaves the chunk's actor, seq and weights version for
`actors.sender.ChunkSender` to stamp.

The per-step work is vectorised over envs (numpy fancy indexing into preallocated per-env arrays);
only episode ends and chunk emission loop over the envs concerned.
"""

from __future__ import annotations

import numpy as np

from common.wire import Chunk


class NStepBuilder:
    """Turns vector-env steps into n-step transitions, emitted as per-env chunks.

    Args:
        num_envs: envs in the vector (N).
        n: the n of n-step returns (>= 1).
        discount: gamma.
        chunk_size: completed transitions per emitted chunk (K).
        obs_size: observation length (D).

    Call `add` once per vector step; it returns (env, chunk) for each chunk that became complete
    (usually none).
    """

    def __init__(self, num_envs: int, n: int, discount: float, chunk_size: int, obs_size: int):
        if num_envs < 1 or n < 1 or chunk_size < 1 or obs_size < 1:
            raise ValueError("num_envs, n, chunk_size and obs_size must be >= 1")
        if not 0.0 <= discount <= 1.0:
            raise ValueError(f"discount must be in [0, 1], got {discount}")
        self.num_envs = num_envs
        self.n = n
        self.discount = float(discount)
        self.chunk_size = chunk_size
        self.obs_size = obs_size
        self._powers = self.discount ** np.arange(n + 1, dtype=np.float64)  # gamma^0 .. gamma^n
        # Between emissions an env holds < chunk_size + n completed plus < n pending transitions;
        # each transition owns at most two observation rows (its own and a final observation).
        self._tr_cap = chunk_size + 2 * n + 1
        self._obs_cap = 2 * self._tr_cap + 2
        e = num_envs
        self._obs = np.zeros((e, self._obs_cap, obs_size), dtype=np.float32)
        self._obs_count = np.zeros(e, dtype=np.int64)  # rows used per env
        self._cur = np.zeros(e, dtype=np.int64)  # row of the observation the next action is taken from
        self._tr_obs = np.zeros((e, self._tr_cap), dtype=np.int64)
        self._tr_next = np.full((e, self._tr_cap), -1, dtype=np.int64)
        self._tr_action = np.zeros((e, self._tr_cap), dtype=np.int64)
        self._tr_reward = np.zeros((e, self._tr_cap), dtype=np.float64)
        self._tr_discount = np.zeros((e, self._tr_cap), dtype=np.float64)
        self._tr_count = np.zeros(e, dtype=np.int64)  # transitions held per env
        self._complete = np.zeros(e, dtype=np.int64)  # completed prefix length per env
        self._ep_len = np.zeros(e, dtype=np.int64)  # steps of the current episode held (capped at n)
        self._started = False
        self._envs = np.arange(e)

    @property
    def pending(self) -> np.ndarray:
        """(N,) transitions per env not yet emitted (completed or still waiting for later steps)."""
        return self._tr_count.copy()

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        next_obs: np.ndarray,
        final_obs: np.ndarray | None = None,
    ) -> list[tuple[int, Chunk]]:
        """Record one vector step and return (env, chunk) for each chunk completed by it.

        `obs` is the (N, D) observation the actions were taken from; it is read on the first call
        only (afterwards it must be the previous call's `next_obs`, which the builder already holds).
        `final_obs` (N, D) is required when any env is done (its rows for other envs are ignored).
        """
        envs = self._envs
        if not self._started:
            self._obs[:, 0] = obs
            self._obs_count[:] = 1
            self._cur[:] = 0
            self._started = True
        rewards = np.asarray(rewards, dtype=np.float64)
        done = np.logical_or(terminated, truncated)
        t = self._tr_count.copy()
        self._tr_obs[envs, t] = self._cur
        self._tr_action[envs, t] = actions
        self._tr_reward[envs, t] = 0.0
        self._tr_next[envs, t] = -1
        # Add gamma^a * r to the transitions a steps back, within the current episode.
        ep_len = self._ep_len
        for a in range(min(self.n, int(ep_len.max()) + 1)):
            if a == 0:
                self._tr_reward[envs, t] += rewards
            else:
                m = ep_len >= a
                self._tr_reward[envs[m], t[m] - a] += self._powers[a] * rewards[m]
        self._tr_count += 1
        self._ep_len = np.minimum(ep_len + 1, self.n)

        going = ~done
        if going.all():
            rows = self._obs_count
            self._obs[envs, rows] = next_obs
            self._cur[:] = rows
            self._obs_count = rows + 1
            full = self._ep_len >= self.n
            if full.any():
                fe = envs[full]
                idx = t[full] - (self.n - 1)
                self._tr_next[fe, idx] = rows[full]
                self._tr_discount[fe, idx] = self._powers[self.n]
                self._complete[fe] += 1
        else:
            ge = envs[going]
            if ge.size:
                rows = self._obs_count[ge]
                self._obs[ge, rows] = next_obs[ge]
                self._cur[ge] = rows
                self._obs_count[ge] = rows + 1
                full = self._ep_len[ge] >= self.n
                fe = ge[full]
                idx = t[fe] - (self.n - 1)
                self._tr_next[fe, idx] = rows[full]
                self._tr_discount[fe, idx] = self._powers[self.n]
                self._complete[fe] += 1
            if final_obs is None:
                raise ValueError("final_obs is required at a step where an env's episode ended")
            for e in np.flatnonzero(done):
                self._end_episode(int(e), bool(terminated[e]), final_obs[e], next_obs[e])

        out: list[tuple[int, Chunk]] = []
        if (self._complete >= self.chunk_size).any():
            for e in np.flatnonzero(self._complete >= self.chunk_size):
                while self._complete[e] >= self.chunk_size:
                    out.append((int(e), self._emit(int(e), self.chunk_size)))
        return out

    def flush(self) -> list[tuple[int, Chunk]]:
        """Emit every completed transition now as (env, chunk), chunks shorter than chunk_size; pending ones stay."""
        out = []
        for e in range(self.num_envs):
            while self._complete[e] > 0:
                out.append((e, self._emit(e, min(int(self._complete[e]), self.chunk_size))))
        return out

    # ---- internals ----------------------------------------------------------------------
    def _end_episode(self, e: int, terminated: bool, final_obs: np.ndarray, first_obs: np.ndarray) -> None:
        """Complete the env's pending transitions with the shorter horizon; start the next episode."""
        final_row = int(self._obs_count[e])
        self._obs[e, final_row] = final_obs
        self._obs[e, final_row + 1] = first_obs
        self._obs_count[e] = final_row + 2
        self._cur[e] = final_row + 1
        last = int(self._tr_count[e]) - 1
        waiting = int(self._ep_len[e])  # this step's transition included
        # The oldest of them may have the full horizon n; the younger ones get a shorter one.
        for age in range(waiting):
            i = last - age
            self._tr_next[e, i] = final_row
            self._tr_discount[e, i] = 0.0 if terminated else self._powers[age + 1]
        self._complete[e] += waiting
        self._ep_len[e] = 0

    def _emit(self, e: int, k: int) -> Chunk:
        """Cut the first k completed transitions of env e into a chunk and compact what remains."""
        first_row = int(self._tr_obs[e, 0])
        last_row = int(self._tr_next[e, k - 1])  # next indices never decrease along the segment
        chunk = Chunk(
            actor="",
            seq=0,
            weights_version=-1,
            obs=self._obs[e, first_row : last_row + 1].copy(),
            obs_index=(self._tr_obs[e, :k] - first_row).astype(np.int32),
            next_obs_index=(self._tr_next[e, :k] - first_row).astype(np.int32),
            action=self._tr_action[e, :k].copy(),
            reward=self._tr_reward[e, :k].astype(np.float32),
            discount=self._tr_discount[e, :k].astype(np.float32),
        )
        # Keep the rest: transitions from k on, and observation rows from the first one they use
        # (or the current observation when none remain).
        count = int(self._tr_count[e])
        rest = count - k
        base = int(self._tr_obs[e, k]) if rest > 0 else int(self._cur[e])
        rows = int(self._obs_count[e])
        self._obs[e, : rows - base] = self._obs[e, base:rows]
        self._obs_count[e] = rows - base
        self._cur[e] -= base
        for arr in (self._tr_obs, self._tr_next, self._tr_action, self._tr_reward, self._tr_discount):
            arr[e, :rest] = arr[e, k:count]
        self._tr_obs[e, :rest] -= base
        nxt = self._tr_next[e, :rest]
        nxt[nxt >= 0] -= base
        self._tr_count[e] = rest
        self._complete[e] -= k
        return chunk
