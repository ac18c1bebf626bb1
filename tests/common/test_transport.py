"""Zenoh sessions: loopback by default, two real sessions talk, TLS works with a test-made certificate."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from common.config import Config, ConfigError, ZenohConfig
from common.transport import (
    free_loopback_endpoint,
    install_signal_handlers,
    is_loopback_endpoint,
    run_zenoh_config,
    session_scope,
    zenoh_config,
)
from common.trust import make_credentials

DEADLINE_S = 15.0


def poll(fn, deadline_s: float = DEADLINE_S):
    """Call fn until it returns something truthy or the deadline passes; returns the last result."""
    end = time.monotonic() + deadline_s
    while True:
        result = fn()
        if result or time.monotonic() > end:
            return result
        time.sleep(0.02)


def test_default_config_listens_on_loopback_only_without_multicast():
    config = zenoh_config(ZenohConfig())
    assert config.get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("scouting/gossip/enabled") == "true"
    assert config.get_json("mode") == '"peer"'
    assert config.get_json("timestamping/enabled") == "true"
    assert int(config.get_json("transport/link/tx/lease")) <= 5000
    # an empty listen list must not fall back to zenoh's all-interfaces default
    assert zenoh_config(ZenohConfig(listen=[])).get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'


def test_non_loopback_listen_needs_explicit_opt_in():
    for endpoint in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/192.168.1.5:7447", "tcp/myhost:7447"):
        assert not is_loopback_endpoint(endpoint)
        with pytest.raises(ConfigError, match="listen_beyond_loopback"):
            zenoh_config(ZenohConfig(listen=[endpoint]))
        with pytest.raises(ConfigError, match="listen_beyond_loopback"):
            zenoh_config(ZenohConfig(), listen=[endpoint])
    config = zenoh_config(ZenohConfig(listen_beyond_loopback=True), listen=["tcp/0.0.0.0:7447"])
    assert config.get_json("listen/endpoints") == '["tcp/0.0.0.0:7447"]'
    for endpoint in ("tcp/127.0.0.1:1", "tcp/[::1]:1", "tcp/localhost:1", "unixsock-stream//tmp/x.sock"):
        assert is_loopback_endpoint(endpoint)


def test_bad_settings_are_config_errors():
    with pytest.raises(ConfigError, match="zenoh.mode"):
        Config(zenoh=ZenohConfig(mode="hub")).validate()
    with pytest.raises(ConfigError, match="protocol/address"):
        zenoh_config(ZenohConfig(connect=["127.0.0.1:7447"]))
    with pytest.raises(ConfigError, match="port"):
        zenoh_config(ZenohConfig(connect=["tcp/127.0.0.1"]))
    with pytest.raises(ConfigError, match="connect"):
        zenoh_config(ZenohConfig(mode="client"))
    with pytest.raises(ConfigError, match="tls_root_ca"):
        zenoh_config(ZenohConfig(tls_root_ca="/nonexistent/ca.pem"))
    with pytest.raises(ConfigError, match="tls_root_ca"):
        zenoh_config(ZenohConfig(listen=["tls/127.0.0.1:0"]))


def test_two_sessions_exchange_put_and_query_on_loopback():
    endpoint = free_loopback_endpoint()
    zcfg = ZenohConfig()
    with session_scope(zcfg, listen=[endpoint]) as hub, session_scope(zcfg, connect=[endpoint]) as peer:
        subscriber = hub.declare_subscriber("test/put")
        queryable = hub.declare_queryable("test/query")

        def serve():  # replies from a worker thread, never from a callback
            for query in queryable:
                with query:
                    query.reply("test/query", b"pong:" + query.payload.to_bytes())
                return

        server = threading.Thread(target=serve, daemon=True)
        server.start()

        def ask():
            replies = list(peer.get("test/query", payload=b"ping", timeout=1.0))
            return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

        assert poll(ask) == [b"pong:ping"]
        server.join(timeout=DEADLINE_S)

        def put_and_receive():
            peer.put("test/put", b"hello")
            sample = subscriber.try_recv()
            return sample.payload.to_bytes() if sample is not None else None

        assert poll(put_and_receive) == b"hello"
    assert hub.is_closed() and peer.is_closed()


def test_deploy_side_logins_are_used_only_when_set(tmp_path):
    """A robot's zenoh with usrpwd: a listening session with `auth_dictionary` admits only a client that
    logs in with `username` + `password_file`; nothing is set by default."""
    assert json.loads(zenoh_config(ZenohConfig()).get_json("transport/auth/usrpwd")) == {
        "user": None, "password": None, "dictionary_file": None}
    dictionary = tmp_path / "robot.dict"
    dictionary.write_text("agent:s3cret\n")
    good, bad = tmp_path / "good.txt", tmp_path / "bad.txt"
    good.write_text("s3cret\n")
    bad.write_text("guess\n")
    endpoint = free_loopback_endpoint()
    robot = ZenohConfig(auth_dictionary=str(dictionary))
    with session_scope(robot, listen=[endpoint]) as bridge:
        subscriber = bridge.declare_subscriber("cmd_vel")
        agent = ZenohConfig(mode="client", connect=[endpoint], username="agent", password_file=str(good))
        with session_scope(agent) as session:
            assert poll(lambda: session.put("cmd_vel", b"go") or subscriber.try_recv()) is not None
        for stranger in (ZenohConfig(mode="client", connect=[endpoint]),
                         ZenohConfig(mode="client", connect=[endpoint], username="agent", password_file=str(bad))):
            with pytest.raises(ConfigError, match="Unable to connect"):
                session_scope(stranger).__enter__()
    with pytest.raises(ConfigError, match="together"):
        zenoh_config(ZenohConfig(username="agent"))
    with pytest.raises(ConfigError, match="password_file"):
        zenoh_config(ZenohConfig(username="agent", password_file=str(tmp_path / "missing")))
    with pytest.raises(ConfigError, match="auth_dictionary"):
        zenoh_config(ZenohConfig(auth_dictionary=str(tmp_path / "missing")))


def test_a_run_session_needs_credentials_unless_auth_is_off(tmp_path, caplog):
    with pytest.raises(ConfigError, match="zenoh.credentials"):
        run_zenoh_config(ZenohConfig(run_id="r", connect=["tcp/127.0.0.1:1"]), "actor")
    with pytest.raises(ConfigError, match="role"):
        run_zenoh_config(ZenohConfig(run_id="r"), "root")
    creds = make_credentials(tmp_path / "credentials.json")
    learner = run_zenoh_config(ZenohConfig(run_id="r", credentials=str(creds.path)), "learner")
    assert learner.get_json("mode") == '"router"'
    assert json.loads(learner.get_json("access_control"))["default_permission"] == "deny"
    actor = run_zenoh_config(ZenohConfig(run_id="r", credentials=str(creds.path), connect=["tcp/127.0.0.1:1"]),
                             "actor")
    assert actor.get_json("mode") == '"client"'
    assert json.loads(actor.get_json("transport/auth/usrpwd/user")) == "actor"
    plain = run_zenoh_config(ZenohConfig(run_id="r", auth=False), "actor")
    assert plain.get_json("mode") == '"peer"' and "zenoh.auth = false" in caplog.text


def test_session_scope_closes_on_exception():
    captured = []
    with pytest.raises(RuntimeError):
        with session_scope(ZenohConfig()) as session:
            captured.append(session)
            raise RuntimeError("boom")
    assert captured[0].is_closed()


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def make_certificates(directory: Path, name: str) -> tuple[Path, Path, Path]:
    """A throw-away CA and a certificate for localhost/127.0.0.1 signed by it: (ca, cert, key)."""
    assert shutil.which("openssl"), "the openssl CLI is needed to make test certificates"
    directory.mkdir(parents=True, exist_ok=True)
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", f"/CN={name}-ca", cwd=directory)
    _openssl("req", *ec, "-keyout", "key.pem", "-out", "req.csr", "-subj", "/CN=localhost", cwd=directory)
    (directory / "ext.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", "req.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", "cert.pem", "-days", "2", "-extfile", "ext.cnf", cwd=directory)
    return directory / "ca.pem", directory / "cert.pem", directory / "key.pem"


def tls_config(ca: Path, cert: Path, key: Path) -> ZenohConfig:
    return ZenohConfig(tls_root_ca=str(ca), tls_certificate=str(cert), tls_private_key=str(key))


def test_tls_round_trip_on_loopback_and_foreign_certificates_are_refused(tmp_path):
    good = tls_config(*make_certificates(tmp_path / "good", "arenaz"))
    rogue = tls_config(*make_certificates(tmp_path / "rogue", "rogue"))
    endpoint = free_loopback_endpoint("tls")
    assert endpoint.startswith("tls/127.0.0.1:")
    tls_settings = zenoh_config(good, listen=[endpoint]).get_json("transport/link/tls")
    assert '"enable_mtls":true' in tls_settings and "cert.pem" in tls_settings
    with session_scope(good, listen=[endpoint]) as hub:
        subscriber = hub.declare_subscriber("secure/put")
        with session_scope(good, connect=[endpoint]) as peer:

            def put_and_receive():
                peer.put("secure/put", b"over tls")
                sample = subscriber.try_recv()
                return sample.payload.to_bytes() if sample is not None else None

            assert poll(put_and_receive) == b"over tls"
            assert peer.zid() in list(hub.info.peers_zid())
        # A peer whose certificate another CA signed never joins (mutual TLS). Absence can only be
        # checked over a bounded window; the good peer above joined within the same kind of window.
        with session_scope(rogue, connect=[endpoint]) as intruder:
            assert not poll(lambda: intruder.zid() in list(hub.info.peers_zid()), deadline_s=1.5)
            intruder.put("secure/put", b"intrusion")
            received = []
            while (sample := subscriber.try_recv()) is not None:
                received.append(sample.payload.to_bytes())
            assert b"intrusion" not in received


def test_signal_handlers_set_the_stop_event():
    stop = threading.Event()
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        install_signal_handlers(stop)
        signal.raise_signal(signal.SIGTERM)
        assert poll(stop.is_set, 5.0)
        stop.clear()
        signal.raise_signal(signal.SIGINT)
        assert stop.is_set()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
