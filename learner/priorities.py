"""Priority updates: the learner's new absolute TD errors back to the replay service (prioritized replay).

After each update on a prioritized batch, `PriorityPublisher.publish` puts one `wire.PriorityUpdate`
(the batch's insert positions, `batch.index`, and |y - Q(s, a)| from `DQNLearner.td_errors`) on
`replay/priorities`, with congestion control DROP: nothing waits for the replay, and a lost update is
harmless (those transitions keep their previous priority until they are drawn again). The replay
checks and applies it (replay/service.py), dropping positions overwritten since they were drawn.
Values are clipped to `wire.MAX_PRIORITY` (NaN too), as the actors' are.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
import zenoh

from common import wire
from common.transport import undeclare

log = logging.getLogger(__name__)


class PriorityPublisher:
    """Publishes `PriorityUpdate`s on the run's `replay/priorities`; `sent` counts them, `close()` undeclares."""

    def __init__(self, session, keys, run: str) -> None:
        self.run = run
        self.sent = 0
        self._publisher = session.declare_publisher(keys.replay_priorities,
                                                    congestion_control=zenoh.CongestionControl.DROP)

    def publish(self, index: torch.Tensor, td_errors: torch.Tensor) -> None:
        """The new priorities `td_errors` (B,) of the transitions at `index` (B,)."""
        td = td_errors.detach().to("cpu", torch.float64).numpy()
        td = np.nan_to_num(np.minimum(td, wire.MAX_PRIORITY), nan=wire.MAX_PRIORITY).astype(np.float32)
        message = wire.PriorityUpdate(index=index.to("cpu", torch.int64).numpy(), priority=td)
        try:
            self._publisher.put(wire.encode(message, self.run))
            self.sent += 1
        except Exception as e:  # a closing session: the update is lost, which is harmless
            log.debug("priority update not sent: %s", e)

    def close(self) -> None:
        undeclare(self._publisher)
