"""Initial priorities (Ape-X, Horgan et al. 2018): each chunk's absolute TD errors by the actor's own network.

With `replay.prioritized` the actor computes, for every transition of a chunk before it goes out,

    |TD| = | reward + discount * max_a Q(s', a) - Q(s, a_taken) |

with its current copy of the network (the learner's last broadcast; no target network here, as in
Ape-X's actors), one forward pass over the chunk's M observations (each stored once). The replay
service draws new transitions by these at once, instead of giving every new one the largest priority
seen. Without `replay.prioritized` the actor computes nothing and the chunk's `priority` is empty.

Values are clipped to `wire.MAX_PRIORITY` (a NaN, from a diverging network, becomes that too), so a
chunk is never refused for its priorities.
"""

from __future__ import annotations

import numpy as np

from common.policy import Policy
from common.wire import MAX_PRIORITY, Chunk


def td_priorities(policy: Policy, chunk: Chunk) -> np.ndarray:
    """The chunk's (K,) float32 absolute n-step TD errors under `policy`'s network."""
    q = policy.q_values(chunk.obs).astype(np.float64)  # (M, A)
    taken = q[chunk.obs_index, chunk.action]
    target = chunk.reward + chunk.discount * q[chunk.next_obs_index].max(axis=1)
    td = np.abs(target - taken)
    return np.nan_to_num(np.minimum(td, MAX_PRIORITY), nan=MAX_PRIORITY).astype(np.float32)
