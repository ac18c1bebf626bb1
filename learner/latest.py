"""Publish a value to the run and serve the latest one to late joiners.

`LatestPublisher.publish(payload)` puts the encoded message on its key with congestion control BLOCK
(reliable: a weights or phase message must not be dropped) and keeps it as "latest"; queries on the
latest key (`weights/latest`, or the phase's own key) are answered with it, so a process that starts
late (an actor restarted after a crash, or started by hand) asks once and is up to date. Queries are
served from a worker thread that polls the queryable's channel: no zenoh calls or blocking inside
callbacks.
"""

from __future__ import annotations

import logging
import threading

import zenoh

from common.transport import undeclare

log = logging.getLogger(__name__)


class LatestPublisher:
    """Publishes payloads on `key` and answers queries on `latest_key` (default: `key`) with the last one.

    `close()` undeclares both and joins the worker thread.
    """

    def __init__(self, session: zenoh.Session, key: str, latest_key: str | None = None) -> None:
        self.latest_key = latest_key or key
        self.published = 0
        self.served = 0
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self._publisher = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        self._queryable = session.declare_queryable(self.latest_key)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"latest:{self.latest_key}", daemon=True)
        self._thread.start()

    def publish(self, payload: bytes) -> None:
        """Put `payload` on the key and keep it for late joiners."""
        with self._lock:
            self._latest = payload
        self._publisher.put(payload)
        self.published += 1

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                query = self._queryable.try_recv()
            except Exception as e:  # channel closed at shutdown
                log.debug("%s queryable closed: %s", self.latest_key, e)
                return
            if query is None:
                self._stop.wait(0.005)
                continue
            with self._lock:
                latest = self._latest
            try:
                with query:  # finalises the query (no reply yet = the asker sees none, retries)
                    if latest is not None:
                        query.reply(self.latest_key, latest)
                        self.served += 1
            except Exception as e:  # the asker went away: nothing to do
                log.debug("%s reply failed: %s", self.latest_key, e)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        undeclare(self._queryable, self._publisher)
