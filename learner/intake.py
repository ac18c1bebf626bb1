"""What the actors and the replay service report, taken in by the learner each loop turn.

`ReportIntake` subscribes to the run's episode results (`episodes/*`, a FIFO: every result counts),
actor stats (`actors/*/stats`) and replay stats (`replay/stats`), both latest-only rings, and on
`drain()` folds what arrived into `Progress` (learner/progress.py), which believes a report only
within what the run can produce (learner/reports.py). At most 1,000 messages per key and turn, so
updates keep going under a flood; a message that does not decode is dropped, counted and logged.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import zenoh

from common import wire
from common.keys import Keys
from common.transport import undeclare
from learner.progress import Progress

log = logging.getLogger("learner")

MAX_PER_TURN = 1000  # messages taken per key and loop turn


class ReportIntake:
    """The learner's subscriptions to reports; `drain()` each turn, `close()` before the session closes.

    Args:
        session, keys, run: the learner's session and its run.
        progress: where reports go.
        version: the learner's current weights version (what actors' reports are compared with).
        phase: the current phase index (episodes of an older phase do not count in the success window).
        stage: the current stage name (logged with each episode).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, run: str, progress: Progress,
                 version: Callable[[], int], phase: Callable[[], int], stage: Callable[[], str]):
        self.run, self.progress = run, progress
        self._version, self._phase, self._stage = version, phase, stage
        self.rejected = 0
        self._subs = [
            (session.declare_subscriber(keys.episodes_all, zenoh.handlers.FifoChannel(4096)),
             wire.Episodes, self._on_episodes),
            (session.declare_subscriber(keys.actor_stats_all, zenoh.handlers.RingChannel(256)),
             wire.ActorStats, self._on_actor_stats),
            (session.declare_subscriber(keys.replay_stats, zenoh.handlers.RingChannel(16)),
             wire.ReplayStats, progress.add_replay_stats),
        ]

    def drain(self) -> None:
        """Fold in what arrived since the last call."""
        for sub, kind, handle in self._subs:
            for _ in range(MAX_PER_TURN):
                sample = sub.try_recv()
                if sample is None:
                    break
                try:
                    handle(wire.decode(sample.payload.to_bytes(), kind, self.run))
                except wire.WireError as e:
                    self.rejected += 1
                    log.warning("rejected a message on %s: %s", sample.key_expr, e)

    def _on_actor_stats(self, message: wire.ActorStats) -> None:
        self.progress.add_actor_stats(message, self._version())

    def _on_episodes(self, message: wire.Episodes) -> None:
        version, phase, stage = self._version(), self._phase(), self._stage()
        for result in message.results:  # an actor that has not switched yet still sends the old phase's
            self.progress.add_episode(result, version, stage=stage, in_window=result.phase == phase)

    def close(self) -> None:
        undeclare(*(sub for sub, _, _ in self._subs))
