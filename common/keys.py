"""Every zenoh key expression of arenaz, built in one place.

All keys of a run live under ``<namespace>/<run_id>/``, so two runs (or two namespaces) on one
network never see each other's messages:

| key                       | who, how                                               | payload kind          |
|---------------------------|--------------------------------------------------------|-----------------------|
| `replay/insert`           | replay queryable; actors query, the reply is the ack   | `chunk` -> `ack`      |
| `replay/sample`           | replay queryable; the learner queries                  | `sample_request` -> `batch` |
| `replay/stats`            | replay publishes, 1 Hz                                 | `replay_stats`        |
| `replay/priorities`       | the learner publishes (DROP), the replay subscribes    | `priority_update`     |
| `weights`                 | the learner publishes (congestion control BLOCK)       | `weights`             |
| `weights/latest`          | learner queryable, for late joiners                    | `weights`             |
| `episodes/<actor_id>`     | actors publish (BLOCK)                                 | `episodes`            |
| `actors/<actor_id>/stats` | actors publish, 1 Hz                                   | `actor_stats`         |
| `alive/<role>/<id>/<zid>` | every process holds a liveliness token (zid: its session's zenoh id) | -       |
| `control/stop`            | the learner publishes                                  | `control`             |
| `control/phase`           | the learner publishes (BLOCK) and answers queries      | `phase`               |

The messages themselves are declared in `common/wire.py`.

>>> k = Keys("arenaz", "run1")
>>> k.replay_insert, k.episodes("a0"), k.alive("actor", "a0", "1f2e")
('arenaz/run1/replay/insert', 'arenaz/run1/episodes/a0', 'arenaz/run1/alive/actor/a0/1f2e')
>>> k.alive_of("actor"), k.parse_alive("arenaz/run1/alive/actor/a0/1f2e")
('arenaz/run1/alive/actor/*/*', ('actor', 'a0', '1f2e'))

Who may use which key is the role table in `common/trust.py`.
"""

from __future__ import annotations

import secrets
import time

# Characters with a meaning in zenoh key expressions (wildcards, selectors, DSL) or that make keys
# hard to type/log; none may appear in a namespace, run id, actor id, role or ident.
_FORBIDDEN = set("*$#?") | set(" \t\r\n\x00")
MAX_CHUNK_CHARS = 128


def _check_chunk(value: str, what: str, allow_slash: bool = False) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{what} must be a non-empty string, got {value!r}")
    if len(value) > (MAX_CHUNK_CHARS * 4 if allow_slash else MAX_CHUNK_CHARS):
        raise ValueError(f"{what} {value[:40]!r}... is too long")
    bad = sorted(set(value) & _FORBIDDEN)
    if bad:
        raise ValueError(f"{what} {value!r} contains forbidden characters {bad} (no '*', '$', '#', '?', whitespace)")
    if allow_slash:
        if value.startswith("/") or value.endswith("/") or "//" in value:
            raise ValueError(f"{what} {value!r}: no leading, trailing or doubled '/'")
    elif "/" in value:
        raise ValueError(f"{what} {value!r} must not contain '/'")
    if any(part in (".", "..") for part in value.split("/")):
        raise ValueError(f"{what} {value!r} must not contain '.' or '..' chunks")
    return value


class Keys:
    """The key expressions of one run: every key under ``<namespace>/<run_id>/``."""

    def __init__(self, namespace: str, run_id: str):
        self.namespace = _check_chunk(namespace, "namespace", allow_slash=True)
        self.run_id = _check_chunk(run_id, "run id")
        self.prefix = f"{self.namespace}/{self.run_id}"

    def __repr__(self) -> str:
        return f"Keys({self.namespace!r}, {self.run_id!r})"

    # ---- replay ----
    @property
    def replay_insert(self) -> str:
        return f"{self.prefix}/replay/insert"

    @property
    def replay_sample(self) -> str:
        return f"{self.prefix}/replay/sample"

    @property
    def replay_stats(self) -> str:
        return f"{self.prefix}/replay/stats"

    @property
    def replay_priorities(self) -> str:
        return f"{self.prefix}/replay/priorities"

    # ---- weights ----
    @property
    def weights(self) -> str:
        return f"{self.prefix}/weights"

    @property
    def weights_latest(self) -> str:
        return f"{self.prefix}/weights/latest"

    # ---- control ----
    @property
    def control(self) -> str:
        return f"{self.prefix}/control/stop"

    @property
    def phase(self) -> str:
        return f"{self.prefix}/control/phase"

    # ---- per actor ----
    def episodes(self, actor_id: str) -> str:
        return f"{self.prefix}/episodes/{_check_chunk(actor_id, 'actor id')}"

    @property
    def episodes_all(self) -> str:
        return f"{self.prefix}/episodes/*"

    def actor_stats(self, actor_id: str) -> str:
        return f"{self.prefix}/actors/{_check_chunk(actor_id, 'actor id')}/stats"

    @property
    def actor_stats_all(self) -> str:
        return f"{self.prefix}/actors/*/stats"

    # ---- liveliness ----
    def alive(self, role: str, ident: str, zid: str) -> str:
        """The token of process `ident` of `role` whose zenoh session is `zid` (`str(session.zid())`):
        the zid tells one incarnation of an ident from the next (a restarted actor keeps its ident), and
        a receiver pins the role to the peer that holds it (a reply's `replier_id.zid`)."""
        role, ident, zid = _check_chunk(role, "role"), _check_chunk(ident, "ident"), _check_chunk(zid, "zid")
        return f"{self.prefix}/alive/{role}/{ident}/{zid}"

    def alive_of(self, role: str, ident: str | None = None) -> str:
        """The pattern of every incarnation's token of (`role`, `ident`), or of every ident of `role`."""
        ident_part = "*" if ident is None else _check_chunk(ident, "ident")
        return f"{self.prefix}/alive/{_check_chunk(role, 'role')}/{ident_part}/*"

    def alive_role(self, role: str) -> str:
        """The tokens of every process of `role`."""
        return f"{self.prefix}/alive/{_check_chunk(role, 'role')}/**"

    def parse_alive(self, key: str) -> tuple[str, str, str] | None:
        """(role, ident, zid) of a token key of this run, None for any other key."""
        head = f"{self.prefix}/alive/"
        parts = str(key).removeprefix(head).split("/") if str(key).startswith(head) else []
        return (parts[0], parts[1], parts[2]) if len(parts) == 3 and all(parts) else None

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"


def new_run_id() -> str:
    """A short, unique, key-safe run id: local time plus 6 random hex digits, e.g. 20261214-013000-a1b2c3."""
    return time.strftime("%Y%m%d-%H%M%S") + "-" + secrets.token_hex(3)
