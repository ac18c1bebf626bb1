"""Zenoh sessions for every arenaz process: one config builder, open/close helpers, signals.

The embedded default is safe and needs no router: peer mode, listening on ``tcp/127.0.0.1:0``
(loopback, a free port), multicast scouting off (nothing is announced on the LAN), gossip on (peers
that share one connect endpoint find each other), a 3 s link lease (a dead or frozen peer drops its
liveliness tokens quickly) and timestamping on (needed by zenoh's advanced publisher).

Across machines, set ``zenoh.connect`` (and ``zenoh.listen`` on the hub) in the config or with
``--connect``/``--listen``. Listening on a non-loopback address is refused unless
``zenoh.listen_beyond_loopback = true`` is set explicitly. For TLS, use ``tls/host:port`` endpoints and
set ``zenoh.tls_root_ca``, ``zenoh.tls_certificate`` and ``zenoh.tls_private_key``; with
``zenoh.tls_mutual = true`` (the default) both sides must present a certificate signed by that CA,
which is how to restrict which peers may connect: only holders of a CA-signed certificate get in.

A training run's sessions open with `open_run_session(zcfg, role)`: the learner's as the run's zenoh
router (logins checked against the run's credentials, the access control of `common/trust.py`),
every other as a client logging in as its role; TLS combines with it. Chunks, the heavy stream, take
one hop on the replay's own insert network (`open_insert_session`, `replay.insert_endpoint`).
``zenoh.auth = false`` opts out (plain peer sessions, open to anyone who reaches the endpoint). The
deployment side (agent, bridge) opens plain sessions that log in only when
``zenoh.username``/``zenoh.password_file`` are set, and require logins when listening with ``zenoh.auth_dictionary``.

Usage::

    with session_scope(config.zenoh) as session:   # closed on every exit path
        ...
"""

from __future__ import annotations

import contextlib
import dataclasses
import ipaddress
import json
import logging
import signal
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import zenoh

from common import trust
from common.config import ConfigError, ZenohConfig
from common.keys import Keys

log = logging.getLogger(__name__)

_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")  # never reachable from another host
_LOG_INIT = False


def _endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of ``proto/host:port[?metadata][#config]``; raises ConfigError when malformed."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or not proto or not rest:
        raise ConfigError(f"zenoh endpoint {endpoint!r} is not of the form protocol/address, e.g. tcp/127.0.0.1:7447")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if proto in _LOCAL_PROTOCOLS:
        return proto, address
    if proto not in _IP_PROTOCOLS:
        raise ConfigError(f"zenoh endpoint {endpoint!r}: unknown protocol {proto!r}; "
                          f"allowed: {', '.join(_IP_PROTOCOLS + _LOCAL_PROTOCOLS)}")
    host, colon, port = address.rpartition(":")
    if not colon or not port.isdigit():
        raise ConfigError(f"zenoh endpoint {endpoint!r} needs a numeric port, e.g. {proto}/127.0.0.1:7447")
    return proto, host.strip("[]")


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when the endpoint can only be reached from this host (127.0.0.0/8, ::1, localhost, unix sockets)."""
    proto, host = _endpoint_host(endpoint)
    if proto in _LOCAL_PROTOCOLS:
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name or an interface name: not provably loopback


def free_loopback_endpoint(proto: str = "tcp") -> str:
    """``<proto>/127.0.0.1:<port>`` with a port that was free a moment ago (for tests and hubs)."""
    kind = socket.SOCK_DGRAM if proto in ("udp", "quic") else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"{proto}/127.0.0.1:{port}"


def _insert(config: zenoh.Config, key: str, value) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as e:  # zenoh raises ZError; make it a ConfigError that names the key
        raise ConfigError(f"zenoh rejected {key}={value!r}: {e}") from None


def zenoh_config(
    zcfg: ZenohConfig, *, listen: list[str] | None = None, connect: list[str] | None = None
) -> zenoh.Config:
    """The zenoh.Config of a session; ``listen``/``connect`` (when given) replace ``zcfg``'s lists.

    ``zcfg`` is expected to be checked by `Config.validate` (its mode among the allowed ones).
    Raises ConfigError for a malformed endpoint, a non-loopback listen endpoint without
    ``listen_beyond_loopback``, an incomplete or missing TLS file, or a value zenoh rejects.
    """
    listen_eps = list(zcfg.listen if listen is None else listen)
    connect_eps = list(zcfg.connect if connect is None else connect)
    for ep in connect_eps:
        _endpoint_host(ep)
    if zcfg.mode == "client":
        if not connect_eps:
            raise ConfigError("zenoh.mode = client needs at least one zenoh.connect endpoint (a router)")
        listen_eps = []  # clients never listen
    elif not listen_eps:
        # Never let zenoh fall back to its own default, which listens on every interface.
        listen_eps = ["tcp/127.0.0.1:0"]
    remote = [ep for ep in listen_eps if not is_loopback_endpoint(ep)]
    if remote and not zcfg.listen_beyond_loopback:
        raise ConfigError(
            f"refusing to listen beyond loopback on {', '.join(remote)}; set zenoh.listen_beyond_loopback = true "
            "(e.g. --set zenoh.listen_beyond_loopback=true) to allow it, preferably with TLS"
        )
    for ep in remote:
        if not ep.startswith(("tls/", "quic/")):
            log.warning("zenoh listens on %s without TLS: anyone who can reach it can join the run", ep)

    config = zenoh.Config()
    _insert(config, "mode", zcfg.mode)
    _insert(config, "listen/endpoints", listen_eps)
    _insert(config, "connect/endpoints", connect_eps)
    _insert(config, "scouting/multicast/enabled", False)
    _insert(config, "scouting/gossip/enabled", True)
    _insert(config, "transport/link/tx/lease", int(zcfg.link_lease_ms))
    _insert(config, "timestamping/enabled", True)
    _insert(config, "transport/shared_memory/enabled", bool(zcfg.shared_memory))

    tls_files = {"tls_root_ca": zcfg.tls_root_ca, "tls_certificate": zcfg.tls_certificate,
                 "tls_private_key": zcfg.tls_private_key}
    uses_tls = any(ep.startswith(("tls/", "quic/")) for ep in listen_eps + connect_eps)
    if any(tls_files.values()) or uses_tls:
        _configure_tls(config, zcfg, tls_files, listening=bool(listen_eps))
    _configure_login(config, zcfg)
    return config


def _configure_login(config: zenoh.Config, zcfg: ZenohConfig) -> None:
    """The deployment side's zenoh usrpwd: log in as `username`, require logins from `auth_dictionary`."""
    if bool(zcfg.username) != bool(zcfg.password_file):
        raise ConfigError("zenoh.username and zenoh.password_file must be given together (the robot's zenoh login)")
    usrpwd = {}
    if zcfg.username:
        try:
            password = Path(zcfg.password_file).read_text().strip()
        except OSError as e:
            raise ConfigError(f"zenoh.password_file = {zcfg.password_file!r}: {e.strerror or e}") from None
        if not password:
            raise ConfigError(f"zenoh.password_file {zcfg.password_file!r} is empty")
        usrpwd.update(user=zcfg.username, password=password)
    if zcfg.auth_dictionary:
        if not Path(zcfg.auth_dictionary).is_file():
            raise ConfigError(f"zenoh.auth_dictionary = {zcfg.auth_dictionary!r} is not a readable file "
                              "(user:password lines)")
        usrpwd["dictionary_file"] = zcfg.auth_dictionary
    if usrpwd:
        _insert(config, "transport/auth/usrpwd", usrpwd)


def run_zenoh_config(zcfg: ZenohConfig, role: str, *, listen: list[str] | None = None,
                     connect: list[str] | None = None) -> zenoh.Config:
    """The zenoh.Config of `role`'s session in the run of `zcfg` (its namespace, run id, credentials).

    The learner's is the run's router: it listens, checks logins against the credentials' dictionary
    and applies `trust.access_control`. Any other role's is a client that connects to it and logs in
    as the role. With ``zcfg.auth`` false it is `zenoh_config` as it is (peer mode, no logins).
    """
    if role not in trust.ROLES:
        raise ConfigError(f"unknown role {role!r}; allowed: {', '.join(trust.ROLES)}")
    if not zcfg.auth:
        log.warning("zenoh.auth = false: the run's network admits anyone who reaches its endpoint")
        return zenoh_config(zcfg, listen=listen, connect=connect)
    if not zcfg.credentials:
        raise ConfigError("the run's sessions log in with its credentials: set zenoh.credentials (or --credentials) "
                          "to the run's credentials.json (made by the learner in its run folder, or by "
                          "`python -m common.trust make PATH` for several machines), or opt out with "
                          "zenoh.auth = false")
    creds = trust.load_credentials(zcfg.credentials)
    plain = dataclasses.replace(zcfg, username="", password_file="", auth_dictionary="")
    if role == trust.LEARNER:
        return _login_router(plain, creds, trust.ROLE_TABLE, "learner", listen=listen, connect=connect)
    config = zenoh_config(dataclasses.replace(plain, mode="client"), listen=[], connect=connect)
    _insert(config, "transport/auth/usrpwd", {"user": role, "password": creds.password(role)})
    _insert(config, "connect/timeout_ms", int(zcfg.connect_timeout_s * 1000))
    return config


def insert_zenoh_config(zcfg: ZenohConfig, role: str, endpoint: str, *, zid: str | None = None) -> zenoh.Config:
    """The zenoh.Config of `role`'s session on the replay's insert network (`common/trust.py`).

    The replay's is a router listening on `endpoint` that checks logins against the run's dictionary
    and applies `trust.INSERT_TABLE`; it takes the zenoh id `zid` of its run session, so that an ack
    sent over either network names the holder of the replay's token (`common/holders.py`). An actor's
    is a peer that connects to `endpoint` only (no listening, no gossip) and logs in as the actor;
    it opens while the replay is still down and connects once it is up (zenoh retries the endpoint).
    """
    if role not in ("replay", "actor"):
        raise ConfigError(f"the insert network has the roles replay and actor, not {role!r}")
    if not zcfg.credentials:
        raise ConfigError("the replay's insert network logs in with the run's credentials: set zenoh.credentials")
    creds = trust.load_credentials(zcfg.credentials)
    plain = dataclasses.replace(zcfg, username="", password_file="", auth_dictionary="")
    if role == "replay":
        config = _login_router(plain, creds, trust.INSERT_TABLE, "replay", listen=[endpoint], connect=[])
        if zid is not None:
            _insert(config, "id", zid)
        return config
    config = zenoh_config(dataclasses.replace(plain, mode="peer"), listen=[], connect=[endpoint])
    _insert(config, "listen/endpoints", [])  # an actor never listens: only the replay's router reaches it
    _insert(config, "scouting/gossip/enabled", False)
    _insert(config, "transport/auth/usrpwd", {"user": "actor", "password": creds.password("actor")})
    return config


def _login_router(plain: ZenohConfig, creds: trust.Credentials, table: dict, who: str, *,
                  listen: list[str] | None, connect: list[str] | None) -> zenoh.Config:
    """A router's zenoh.Config (`who`'s) that checks every link's login against the credentials'
    dictionary and applies `table`'s access control (`trust.access_control`) for the run of `plain`."""
    try:
        keys = Keys(plain.namespace, plain.run_id)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if not creds.dictionary.is_file():
        raise ConfigError(f"the {who} checks logins against {creds.dictionary}, which is missing; make it and "
                          f"{creds.path} with `python -m common.trust make {creds.path}`")
    config = zenoh_config(dataclasses.replace(plain, mode="router"), listen=listen, connect=connect)
    _insert(config, "transport/auth/usrpwd", {"dictionary_file": str(creds.dictionary)})
    _insert(config, "access_control", trust.access_control(keys, table))
    return config


def _configure_tls(config: zenoh.Config, zcfg: ZenohConfig, files: dict[str, str], listening: bool) -> None:
    for name, path in files.items():
        if path and not Path(path).is_file():
            raise ConfigError(f"zenoh.{name} = {path!r} is not a readable file")
    if not files["tls_root_ca"]:
        raise ConfigError("TLS needs zenoh.tls_root_ca (the CA that signed the peers' certificates)")
    if bool(files["tls_certificate"]) != bool(files["tls_private_key"]):
        raise ConfigError("zenoh.tls_certificate and zenoh.tls_private_key must be given together")
    has_cert = bool(files["tls_certificate"])
    if (listening or zcfg.tls_mutual) and not has_cert:
        raise ConfigError("TLS listening (and mutual TLS) needs zenoh.tls_certificate and zenoh.tls_private_key")
    tls = "transport/link/tls/"
    _insert(config, tls + "root_ca_certificate", zcfg.tls_root_ca)
    if has_cert:
        _insert(config, tls + "listen_certificate", zcfg.tls_certificate)
        _insert(config, tls + "listen_private_key", zcfg.tls_private_key)
        _insert(config, tls + "connect_certificate", zcfg.tls_certificate)
        _insert(config, tls + "connect_private_key", zcfg.tls_private_key)
    _insert(config, tls + "enable_mtls", bool(zcfg.tls_mutual))
    _insert(config, tls + "verify_name_on_connect", bool(zcfg.tls_verify_name))


def in_arrival_order(callback):
    """A subscriber handler that runs `callback` on zenoh's receiving thread (`indirect=False`), so the
    callbacks of all such subscribers run one at a time in the order their samples arrived.

    zenoh-python's default for a plain function gives each subscriber a Python thread of its own: samples
    sent in one order (a simulator's scan, then its /clock) may be handled in another, and a follower
    woken by the clock may act before its scan is in. The price is CPU: the receiving thread takes the
    GIL for each sample (`bench/zenoh_callback.py`). Only for callbacks that decode, store and notify:
    one that blocks or calls zenoh would hold up the session's receiving.
    """
    return zenoh.handlers.Callback(callback, indirect=False)


def init_logging(level: str = "error") -> None:
    """Route zenoh's own (Rust) log to stderr once per process; RUST_LOG overrides ``level``."""
    global _LOG_INIT
    if not _LOG_INIT:
        _LOG_INIT = True
        try:
            zenoh.init_log_from_env_or(level)
        except Exception:  # already initialised by someone else: fine
            pass


def open_session(zcfg: ZenohConfig, *, listen: list[str] | None = None,
                 connect: list[str] | None = None) -> zenoh.Session:
    """Open a session with `zenoh_config`; the caller must close it (prefer `session_scope`)."""
    config = zenoh_config(zcfg, listen=listen, connect=connect)
    init_logging()
    try:
        return zenoh.open(config)
    except Exception as e:  # e.g. a port already in use, or client mode with no router up
        raise ConfigError(f"cannot open a zenoh session: {e}") from None


def open_run_session(zcfg: ZenohConfig, role: str, *, listen: list[str] | None = None,
                     connect: list[str] | None = None) -> zenoh.Session:
    """Open `role`'s session of the run (see `run_zenoh_config`); the caller must close it.

    A client that cannot reach the router, or whose login is refused, raises ConfigError."""
    config = run_zenoh_config(zcfg, role, listen=listen, connect=connect)
    init_logging()
    try:
        return zenoh.open(config)
    except Exception as e:
        where = ", ".join(connect if connect is not None else zcfg.connect) or "(no zenoh.connect endpoint)"
        hint = (f"is the learner up at {where}, and is zenoh.credentials the run's own file?" if role != trust.LEARNER
                else "is the endpoint's port free?")
        raise ConfigError(f"cannot open the {role}'s zenoh session: {e}; {hint}") from None


def open_insert_session(zcfg: ZenohConfig, role: str, endpoint: str, *, zid: str | None = None) -> zenoh.Session:
    """Open `role`'s session on the replay's insert network (see `insert_zenoh_config`); the caller closes it."""
    config = insert_zenoh_config(zcfg, role, endpoint, zid=zid)
    init_logging()
    try:
        return zenoh.open(config)
    except Exception as e:
        hint = "is its port free?" if role == "replay" else "is zenoh.credentials the run's own file?"
        raise ConfigError(f"cannot open the {role}'s session on the insert network {endpoint}: {e}; {hint}") from None


@contextlib.contextmanager
def session_scope(zcfg: ZenohConfig, *, listen: list[str] | None = None,
                  connect: list[str] | None = None) -> Iterator[zenoh.Session]:
    """``with session_scope(cfg) as session:`` - the session is closed on every exit path."""
    session = open_session(zcfg, listen=listen, connect=connect)
    try:
        yield session
    finally:
        close_session(session)


def close_session(session: zenoh.Session | None) -> None:
    """Close a session, never raising (it may already be closed)."""
    if session is None:
        return
    try:
        if not session.is_closed():
            session.close()
    except Exception as e:
        log.debug("closing zenoh session: %s", e)


def undeclare(*entities) -> None:
    """Undeclare each zenoh subscriber, publisher, queryable or liveliness token given, before the
    session closes; None is skipped, and one already gone with a closing session is not an error."""
    for entity in entities:
        if entity is None:
            continue
        try:
            entity.undeclare()
        except Exception as e:  # already undeclared or the session is gone
            log.debug("undeclaring %s: %s", type(entity).__name__, e)


def install_signal_handlers(stop_event: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop_event`` so the main loop ends and closes its sessions.

    A second SIGINT raises KeyboardInterrupt, for a process stuck somewhere that never checks the event.
    Only possible from the main thread; elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        return

    def _handler(signum, frame):
        if signum == signal.SIGINT and stop_event.is_set():
            raise KeyboardInterrupt
        stop_event.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
