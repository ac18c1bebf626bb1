"""`LatestFollower`: the newest valid message of one zenoh key, handed to the actor once by `poll()`.

The actor follows two such keys, the learner's weights (actors/weights.py) and the run's phase
(actors/phase.py). Both keep only the newest valid message, hand it out once, never block the
simulation, and drop an invalid message with a count by reason and a rate-limited warning; this
class is that shared part. How a message arrives and is checked stays with each follower.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from typing import Generic, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")


class LatestFollower(Generic[T]):
    """The newest accepted message (`_ready`, set by the subclass under `_lock`) and the rejected ones.

    Args:
        what: the messages' name in log lines, e.g. "weights".
    """

    def __init__(self, what: str):
        self._what = what
        self._lock = threading.Lock()
        self._ready: T | None = None  # newest accepted, not yet polled
        self.rejected: Counter[str] = Counter()  # reason -> count

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self.rejected.values())

    def poll(self) -> T | None:
        """The newest accepted message since the last call, or None. Never blocks on the network."""
        if self._ready is None:  # cheap unlocked check on the hot path; confirmed under the lock
            return None
        with self._lock:
            message, self._ready = self._ready, None
        return message

    def reject(self, reason: str, message: str) -> None:
        """Count and log one dropped message (the first ten, then every thousandth)."""
        with self._lock:
            self.rejected[reason] += 1
            n = sum(self.rejected.values())
        if n <= 10 or n % 1000 == 0:
            log.warning("%s rejected (%s), %d rejected so far: %s", self._what, reason, n, message[:300])
