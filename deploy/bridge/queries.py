"""The bridge's queryables (`[ns/]sim/reset`, `[ns/]sim/snapshot`), served without touching the world.

A worker thread per queryable takes each query off zenoh, refuses a payload over the size bound at
once, hands the rest to the bridge's main loop and waits up to 10 s for the answer, which it sends
back as JSON (`reply`) or as an error (`reply_err`). The main loop answers in `serve_pending`, so
the world is only ever touched on its own thread; what a request may hold is checked there
(`deploy.bridge.requests`).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections.abc import Callable

import zenoh

from common.transport import undeclare

log = logging.getLogger("deploy.bridge")

JSON = zenoh.Encoding.APPLICATION_JSON
ANSWER_TIMEOUT_S = 10.0

KINDS = ("reset", "snapshot")
# (kind, payload) -> (ok, JSON-able body); kind is one of KINDS
Handler = Callable[[str, bytes], tuple[bool, dict]]


class BridgeQueries:
    """The reset and snapshot queryables and their worker threads.

    A payload over `max_request_bytes` is refused by the worker (counted in `oversized`) without
    being copied or queued. A handler that raises is answered with an error and logged with its
    traceback (counted in `handler_errors`): no request can stop the main loop or a worker.
    """

    def __init__(self, session: zenoh.Session, reset_key: str, snapshot_key: str, max_request_bytes: int):
        # each worker waits for its answer before taking the next query: at most one request per worker
        self._requests: queue.Queue = queue.Queue()
        self._held: list = []  # taken off the queue, waiting for serve_pending to serve their kind
        self._stop = threading.Event()
        self.max_request_bytes = max_request_bytes
        self.oversized = 0
        self.handler_errors = 0
        self._queryables = [(session.declare_queryable(reset_key), "reset"),
                            (session.declare_queryable(snapshot_key), "snapshot")]
        self._threads = [threading.Thread(target=self._serve, args=(q, kind), name=f"bridge-{kind}", daemon=True)
                         for q, kind in self._queryables]
        for th in self._threads:
            th.start()

    def serve_pending(self, handler: Handler, kinds: tuple[str, ...] = KINDS) -> None:
        """Answer every query of `kinds` waiting for the main loop (called from the main loop); one of
        another kind waits, in its order, for a call that serves its kind."""
        pending, self._held = self._held, []
        while True:
            try:
                pending.append(self._requests.get_nowait())
            except queue.Empty:
                break
        for request in pending:
            if request[0] not in kinds:
                self._held.append(request)
                continue
            kind, payload, slot, done = request
            try:
                slot["reply"] = handler(kind, payload)
            except Exception as e:
                self.handler_errors += 1
                log.exception("sim/%s request failed (%d so far)", kind, self.handler_errors)
                slot["reply"] = (False, {"ok": False, "error": f"the bridge failed on this request: "
                                                              f"{type(e).__name__}: {e}"})
            done.set()

    @property
    def held(self) -> tuple[str, ...]:
        """The kinds of the requests taken off the queue and waiting for a call that serves them."""
        return tuple(request[0] for request in self._held)

    def _serve(self, queryable: zenoh.Queryable, kind: str) -> None:
        """Worker thread: hand each query to the main loop, wait for its answer, reply."""
        while not self._stop.is_set():
            try:
                query = queryable.try_recv()
            except Exception:  # undeclared at shutdown
                return
            if query is None:
                self._stop.wait(0.01)
                continue
            with query:
                try:
                    self._answer(query, kind)
                except Exception as e:  # a reply that zenoh refuses must not end the worker
                    log.error("sim/%s: could not answer a query: %s: %s", kind, type(e).__name__, e)

    def _answer(self, query: zenoh.Query, kind: str) -> None:
        size = len(query.payload) if query.payload is not None else 0
        if size > self.max_request_bytes:
            self.oversized += 1
            query.reply_err(json.dumps({"ok": False, "error": f"a request is at most {self.max_request_bytes} "
                                                              f"bytes, got {size}"}))
            return
        payload = query.payload.to_bytes() if query.payload is not None else b""
        done = threading.Event()
        slot: dict = {}
        self._requests.put((kind, payload, slot, done))
        if not done.wait(ANSWER_TIMEOUT_S) or "reply" not in slot:
            query.reply_err(json.dumps({"ok": False, "error": "bridge did not answer in time"}))
            return
        ok, body = slot["reply"]
        if ok:
            query.reply(query.key_expr, json.dumps(body), encoding=JSON)
        else:
            query.reply_err(json.dumps(body))

    def stop(self) -> None:
        """Stop taking queries (the main loop is ending)."""
        self._stop.set()

    def close(self) -> None:
        """Stop the workers and undeclare the queryables."""
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        undeclare(*(queryable for queryable, _ in self._queryables))
