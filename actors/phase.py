"""Follow the run's phase (stage, reward overrides, seed) as the learner announces it on `control/phase`.

The learner publishes a `wire.Phase` whenever the run moves on (a curriculum stage, the safety phase)
and answers queries on the same key with the current one, so an actor that starts late (restarted
after a crash, or started by hand next to a `--no-spawn` learner) asks once at start-up and plays the
run's current phase from its first step.

The subscriber's callback decodes the small message and keeps the newest one, nothing else; the
actor calls `poll()` between steps. Invalid messages are dropped and counted, never raised.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter

import zenoh

from common import wire
from common.keys import Keys

log = logging.getLogger(__name__)

ASK_TIMEOUT_S = 2.0  # how long start-up waits for the learner's answer (none: play the config's phase)


class PhaseFollower:
    """The newest valid `wire.Phase` of one run; `poll()` hands each new one out once."""

    def __init__(self, session: zenoh.Session, keys: Keys, run: str, ask_timeout_s: float = ASK_TIMEOUT_S):
        self._run = run
        self._lock = threading.Lock()
        self._ready: wire.Phase | None = None
        self.received = 0
        self.rejected: Counter[str] = Counter()  # reason -> count
        self._subscriber = session.declare_subscriber(keys.phase, self._on_sample)
        self._ask(session, keys, ask_timeout_s)

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self.rejected.values())

    def poll(self) -> wire.Phase | None:
        """The newest phase received since the last call, or None. Never blocks on the network."""
        if self._ready is None:  # cheap unlocked check on the hot path; confirmed under the lock
            return None
        with self._lock:
            phase, self._ready = self._ready, None
        return phase

    def close(self) -> None:
        """Undeclare the subscriber (before the session is closed)."""
        try:
            self._subscriber.undeclare()
        except Exception as e:  # already undeclared or the session is gone
            log.debug("undeclaring the phase subscriber: %s", e)

    def reject(self, reason: str, message: str) -> None:
        """Count and log one phase that is dropped: invalid on the wire, or (the actor's call) unplayable."""
        with self._lock:
            self.rejected[reason] += 1
            n = sum(self.rejected.values())
        if n <= 10 or n % 1000 == 0:
            log.warning("phase message rejected (%s), %d rejected so far: %s", reason, n, message[:300])

    def _ask(self, session: zenoh.Session, keys: Keys, timeout_s: float) -> None:
        try:
            for reply in session.get(keys.phase, timeout=timeout_s):
                if reply.ok is not None:
                    self._offer(reply.ok.payload.to_bytes(), announced=False)
        except Exception as e:  # session closing, transport error: the subscriber still works
            log.debug("control/phase query failed: %s", e)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._offer(sample.payload.to_bytes(), announced=True)

    def _offer(self, data: bytes, *, announced: bool) -> None:
        try:
            phase = wire.decode(data, wire.Phase, self._run)
        except wire.WireError as e:
            self.reject(e.reason, str(e))
            return
        with self._lock:
            self.received += 1
            # an announcement is always the newest; a query's answer never overrides one already here
            if announced or self._ready is None:
                self._ready = phase
