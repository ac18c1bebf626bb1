"""Who may say what on a run's network: the role table, zenoh's access control built from it, and
the run's credentials.

A training run is a hub: the learner's session is a zenoh router that checks every link's
user/password (`transport/auth/usrpwd`) and applies `access_control` (default deny); the replay
service, the actors and any observing tool are clients that log in under their role's name. The
router filters by that name what each client may send (ingress) and receive (egress); the
learner's own traffic is local to the router and not filtered.

The role table, one row per role and permission, keys relative to the run's prefix (`common/keys.py`):

| permission  | allows                      | zenoh ACL messages, in (from the client) / out (to it)  |
|-------------|-----------------------------|---------------------------------------------------------|
| `put`       | publish on the key          | in: put / out: declare_subscriber                       |
| `subscribe` | receive what others publish | in: declare_subscriber / out: put                       |
| `query`     | ask the key's queryable     | in: query / out: declare_queryable, reply               |
| `answer`    | serve the key (queryable)   | in: declare_queryable, reply / out: query               |
| `token`     | hold a liveliness token     | in: liveliness_token                                    |
| `watch`     | see liveliness tokens       | in: declare_liveliness_subscriber, liveliness_query     |
|             |                             | out: liveliness_token, reply                            |

`ROLE_TABLE` below is that table. Consequences: only the replay answers `replay/insert` and
`replay/sample` and publishes `replay/stats`; only the learner (the router itself) publishes weights,
control and priority updates and answers `weights/latest` and `control/phase`; actors put chunks (as queries),
episodes and their stats and never receive batches; a tool logged in as `observer` only watches.

Chunks take one hop: with `replay.insert_endpoint` set (the learner sets it for the children it
starts), the replay's session opens a second network for them alone, `INSERT_TABLE`: its own zenoh
router, checking the same logins, where an actor may only ask `replay/insert` and only the replay's
own queryable answers. Without it, chunks go through the learner's router (correct, one hop more).

Credentials: one random password per client role, in a JSON file readable by its owner only,
plus the zenoh dictionary file beside it (`user:password` lines, what the router checks against):

    python -m common.trust make creds.json     # creds.json + creds.dict, mode 0600
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path

from common.config import ConfigError
from common.keys import Keys

LEARNER = "learner"  # the router: its own traffic is local, it has no password and no ACL row
CLIENT_ROLES = ("replay", "actor", "observer")
ROLES = (LEARNER, *CLIENT_ROLES)

# role -> permission -> key expressions relative to the run's prefix
ROLE_TABLE: dict[str, dict[str, tuple[str, ...]]] = {
    "replay": {
        "put": ("replay/stats",),
        "subscribe": ("control/stop", "replay/priorities"),
        "answer": ("replay/insert", "replay/sample"),
        "token": ("alive/replay/**",),
        "watch": ("alive/**",),
    },
    "actor": {
        "put": ("episodes/*", "actors/*/stats"),
        "subscribe": ("weights", "control/stop", "control/phase"),
        "query": ("replay/insert", "weights/latest", "control/phase"),
        "token": ("alive/actor/**",),
        "watch": ("alive/**",),
    },
    "observer": {
        "subscribe": ("episodes/*", "actors/*/stats", "replay/stats", "control/phase"),
        "query": ("control/phase",),
        "watch": ("alive/**",),
    },
}

# permission -> ((flow, zenoh ACL messages), ...)
_MESSAGES: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "put": (("ingress", ("put",)), ("egress", ("declare_subscriber",))),
    "subscribe": (("ingress", ("declare_subscriber",)), ("egress", ("put",))),
    "query": (("ingress", ("query",)), ("egress", ("declare_queryable", "reply"))),
    "answer": (("ingress", ("declare_queryable", "reply")), ("egress", ("query",))),
    "token": (("ingress", ("liveliness_token",)),),
    "watch": (("ingress", ("declare_liveliness_subscriber", "liveliness_query")),
              ("egress", ("liveliness_token", "reply"))),
}


# The replay's insert network (`common.transport.open_insert_session`): chunks, the heavy stream, go
# one hop, straight to the replay's own router, instead of through the learner's. There an actor may
# only ask `replay/insert`, answered by the replay's session itself; nothing else crosses it.
INSERT_TABLE: dict[str, dict[str, tuple[str, ...]]] = {
    "actor": {"query": ("replay/insert",)},
}


def access_control(keys: Keys, table: dict[str, dict[str, tuple[str, ...]]] = ROLE_TABLE) -> dict:
    """Zenoh's `access_control` section for the run of `keys`: default deny, `table` (a role table
    such as `ROLE_TABLE` or `INSERT_TABLE`) allowed, each role matched by its login name.

    >>> acl = access_control(Keys("arenaz", "r1"))
    >>> acl["default_permission"], [s["usernames"] for s in acl["subjects"]]
    ('deny', [['replay'], ['actor'], ['observer']])
    """
    rules, policies = [], []
    for role, permissions in table.items():
        ids = []
        for permission, relative in permissions.items():
            for flow, messages in _MESSAGES[permission]:
                rule_id = f"{role}-{permission}-{flow}"
                rules.append({"id": rule_id, "permission": "allow", "flows": [flow], "messages": list(messages),
                              "key_exprs": [f"{keys.prefix}/{k}" for k in relative]})
                ids.append(rule_id)
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    subjects = [{"id": role, "usernames": [role]} for role in table]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# ---- credentials ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Credentials:
    """The passwords of a run's client roles, loaded from (or written to) `path`.

    `dictionary` is zenoh's dictionary file beside it (same name, `.dict`): what the router checks.
    """

    path: Path
    passwords: dict[str, str]

    @property
    def dictionary(self) -> Path:
        return self.path.with_suffix(".dict")

    def password(self, role: str) -> str:
        """The password of `role`; ConfigError when the file holds none for it."""
        if role not in self.passwords:
            raise ConfigError(f"{self.path} holds no password for role {role!r} (it has: "
                              f"{', '.join(sorted(self.passwords)) or 'none'}); make a full one with "
                              f"`python -m common.trust make {self.path}`")
        return self.passwords[role]


def _write_private(path: Path, text: str) -> None:
    """Write `text` to `path` readable and writable by its owner only (0600), also when it exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)


def make_credentials(path: str | Path) -> Credentials:
    """Fresh random passwords for every client role, written to `path` and its `.dict` (0600 both)."""
    path = Path(path)
    creds = Credentials(path, {role: secrets.token_urlsafe(24) for role in CLIENT_ROLES})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_private(path, json.dumps({"passwords": creds.passwords}, indent=2) + "\n")
        _write_private(creds.dictionary, "".join(f"{r}:{p}\n" for r, p in creds.passwords.items()))
    except OSError as e:
        raise ConfigError(f"cannot write the run's credentials to {path}: {e.strerror or e}") from None
    return creds


def load_credentials(path: str | Path) -> Credentials:
    """Read a credentials file; ConfigError saying what to do when it is missing, unreadable or malformed."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"zenoh.credentials: no file {path}; the learner makes one in its run folder, "
                          f"or make one with `python -m common.trust make {path}`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"zenoh.credentials: cannot read {path}: {e}") from None
    passwords = data.get("passwords") if isinstance(data, dict) else None
    if not isinstance(passwords, dict) or not passwords or not all(
            role in CLIENT_ROLES and isinstance(pw, str) and pw and ":" not in pw and "\n" not in pw
            for role, pw in passwords.items()):
        raise ConfigError(f"zenoh.credentials: {path} is not a credentials file ({{\"passwords\": {{role: "
                          f"password}}}} with roles among {', '.join(CLIENT_ROLES)}); "
                          f"make one with `python -m common.trust make {path}`")
    return Credentials(path, dict(passwords))


def ensure_credentials(path: str | Path) -> Credentials:
    """The credentials at `path`, made first when there are none (a resumed run keeps its own)."""
    path = Path(path)
    if not path.exists():
        return make_credentials(path)
    creds = load_credentials(path)
    if not creds.dictionary.is_file():
        raise ConfigError(f"{path} has no zenoh dictionary file {creds.dictionary} beside it (the router "
                          f"checks logins against it); make both with `python -m common.trust make {path}`")
    return creds


# ---- python -m common.trust make PATH ---------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m common.trust",
        description="Make the credentials of a training run whose processes run on several machines.")
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("make", help="write PATH (the passwords, JSON) and PATH's .dict (zenoh's dictionary)")
    make.add_argument("path", metavar="PATH", help="where to write the credentials, e.g. creds.json")
    make.add_argument("--force", action="store_true", help="replace an existing file (the old passwords stop working)")
    args = parser.parse_args(argv)
    path = Path(args.path)
    if path.exists() and not args.force:
        print(f"error: {path} exists; pass --force to replace it", file=sys.stderr)
        return 2
    try:
        creds = make_credentials(path)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {creds.path} and {creds.dictionary} (mode 0600).\n"
          f"- learner and replay machines: both files (the replay checks the actors' logins on its insert\n"
          f"  network); run with --set zenoh.credentials='\"{creds.path}\"' (or --credentials)\n"
          f"- actor machines: {creds.path} only, the same way, or a copy holding only the actor password:\n"
          f"  {{\"passwords\": {{\"actor\": \"...\"}}}}\n"
          f"Copy them over a private channel (scp), never into a shared or world-readable place.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
