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

import zenoh

from actors.latest import LatestFollower
from common import wire
from common.keys import Keys
from common.transport import undeclare

log = logging.getLogger(__name__)

ASK_TIMEOUT_S = 2.0  # how long start-up waits for the learner's answer (none: play the config's phase)


class PhaseFollower(LatestFollower[wire.Phase]):
    """The newest valid `wire.Phase` of one run; `poll()` hands each new one out once. `reject()` is
    also the actor's to call, for a phase it cannot play."""

    def __init__(self, session: zenoh.Session, keys: Keys, run: str, ask_timeout_s: float = ASK_TIMEOUT_S):
        super().__init__("phase message")
        self._run = run
        self._subscriber = session.declare_subscriber(keys.phase, self._on_sample)
        self._ask(session, keys, ask_timeout_s)

    def close(self) -> None:
        """Undeclare the subscriber (before the session is closed)."""
        undeclare(self._subscriber)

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
            # an announcement is always the newest; a query's answer never overrides one already here
            if announced or self._ready is None:
                self._ready = phase
