"""Weights broadcast: versioned network weights from the learner to every actor.

`publish()` encodes a `Weights` message (version, epsilon, env steps, layout name, hidden widths,
parameter arrays) and puts it on `weights` with congestion control BLOCK (a weights message must not
be dropped). The same encoded bytes are kept as "latest" and served on `weights/latest` to late
joiners (a restarted actor asks once at start-up), from a worker thread that polls the queryable's
channel: no zenoh calls or blocking inside callbacks.
"""

from __future__ import annotations

import logging
import threading

import zenoh

from common import wire
from common.network import state_to_arrays

log = logging.getLogger(__name__)


class WeightsBroadcaster:
    """Publishes weights and answers `weights/latest`. `close()` undeclares both and joins the thread."""

    def __init__(self, session, keys, run: str, layout: str, hidden: list[int]) -> None:
        self.session = session
        self.keys = keys
        self.run = run
        self.layout = layout
        self.hidden = list(hidden)
        self.version = 0
        self.published = 0
        self.served = 0
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self._publisher = session.declare_publisher(
            keys.weights,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._queryable = session.declare_queryable(keys.weights_latest)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="weights-latest", daemon=True)
        self._thread.start()

    def publish(self, net, version: int, epsilon: float, env_steps: int) -> int:
        """Encode and publish the network's weights as `version`; returns the payload size in bytes."""
        message = wire.Weights(
            version=int(version),
            epsilon=float(epsilon),
            env_steps=int(env_steps),
            layout=self.layout,
            hidden=self.hidden,
            state=state_to_arrays(net),
        )
        payload = wire.encode(message, self.run)
        with self._lock:
            self._latest = payload
            self.version = int(version)
        self._publisher.put(payload)
        self.published += 1
        return len(payload)

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                query = self._queryable.try_recv()
            except Exception as e:  # channel closed at shutdown
                log.debug("weights/latest queryable closed: %s", e)
                return
            if query is None:
                self._stop.wait(0.005)
                continue
            with self._lock:
                latest = self._latest
            try:
                with query:  # finalises the query (no reply yet = the asker sees none, retries)
                    if latest is not None:
                        query.reply(self.keys.weights_latest, latest)
                        self.served += 1
            except Exception as e:  # the asker went away: nothing to do
                log.debug("weights/latest reply failed: %s", e)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for entity in (self._queryable, self._publisher):
            try:
                entity.undeclare()
            except Exception as e:  # already gone with the session
                log.debug("undeclare failed: %s", e)
