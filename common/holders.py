"""Which sessions hold a role's liveliness token: what a receiver pins the role to.

Every process of a run holds the token `alive/<role>/<ident>/<zid>` (`Keys.alive`), `zid` being its
own session's zenoh id. A reply names the session that sent it (`reply.replier_id.zid`), so an
actor believes an ack only when it comes from the session holding `alive/replay/0/*`, and the
learner a batch the same way, whatever a stranger on the network answers.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from common.keys import Keys
from common.transport import undeclare

log = logging.getLogger(__name__)


def replier_zid(reply: zenoh.Reply) -> str:
    """The zenoh id of the session that sent `reply` ("" when zenoh names none)."""
    replier = reply.replier_id
    return str(replier.zid) if replier is not None else ""


class TokenHolders:
    """The zenoh ids holding the tokens of process `ident` of `role`, kept by a liveliness subscriber.

    `holds(zid)` is the check; a zid not (yet) seen triggers a liveliness query, at most once per
    `refresh_period_s`, for a token declared just before its holder's first reply. Call `holds` from
    a worker thread, never from a zenoh callback (it may query).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, role: str, ident: str, refresh_period_s: float = 1.0):
        self._session = session
        self._keys = keys
        self._pattern = keys.alive_of(role, ident)
        self._refresh_period_s = refresh_period_s
        self._lock = threading.Lock()
        self._zids: set[str] = set()
        self._next_refresh = 0.0
        self._subscriber = session.liveliness().declare_subscriber(self._pattern, self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        parsed = self._keys.parse_alive(str(sample.key_expr))
        if parsed is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._zids.add(parsed[2])
            else:
                self._zids.discard(parsed[2])

    def zids(self) -> frozenset[str]:
        with self._lock:
            return frozenset(self._zids)

    def holds(self, zid: str) -> bool:
        """Whether the session `zid` holds the token now."""
        if not zid:
            return False
        with self._lock:
            if zid in self._zids:
                return True
            now = time.monotonic()
            if now < self._next_refresh:
                return False
            self._next_refresh = now + self._refresh_period_s
        return zid in self._query()

    def _query(self) -> set[str]:
        try:
            replies = list(self._session.liveliness().get(self._pattern, timeout=1.0))
        except Exception as e:  # a closing session: nobody holds anything any more
            log.debug("liveliness query %s: %s", self._pattern, e)
            return set()
        found = {p[2] for r in replies if r.ok is not None and (p := self._keys.parse_alive(str(r.ok.key_expr)))}
        with self._lock:
            self._zids |= found
        return found

    def close(self) -> None:
        undeclare(self._subscriber)
