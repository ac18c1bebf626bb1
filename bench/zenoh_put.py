"""What a zenoh put costs the publisher, express or batched, and whether batching delays a reply.

    python bench/zenoh_put.py [--bursts 2000] [--round-trips 3000]

Two processes on a loopback endpoint, the options of `deploy.bridge.wire.RosWire.advertise`
(BLOCK, RELIABLE), once with `express=True` and once without:

- bursts: 5 publishers put a 700-byte sample each, then the publisher sleeps 1 ms (a bridge tick's
  odom, tf, clock and camera samples); another process subscribes all of them. Printed: the
  publisher's CPU time per put (its main thread, and the whole process with zenoh's threads).
- round trips: one 100-byte sample to an echo process and back, one at a time; the median and p90.

The last line is the same as JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time

import zenoh

from common.transport import free_loopback_endpoint

PUBLISHERS = 5
PAYLOAD = 700  # [bytes] about an Odometry or a PoseArray of a few people


def _config(key: str, endpoint: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5(key, json.dumps([endpoint]))
    return config


def _publisher(session: zenoh.Session, key: str, express: bool) -> zenoh.Publisher:
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK, express=express,
                                     reliability=zenoh.Reliability.RELIABLE)


def _peer(role: str, endpoint: str, express: bool, seconds: float) -> None:
    """The other process: subscribe the bursts ("sink") or send every ping back ("echo")."""
    session = zenoh.open(_config("connect/endpoints", endpoint))
    try:
        if role == "sink":
            sub = session.declare_subscriber("bench/burst/*", lambda sample: None)
        else:
            pong = _publisher(session, "bench/pong", express)
            sub = session.declare_subscriber("bench/ping", lambda sample: pong.put(sample.payload.to_bytes()))
        time.sleep(seconds)
        sub.undeclare()
    finally:
        session.close()


def _start_peer(role: str, endpoint: str, express: bool, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--peer", role, endpoint, str(int(express)), str(seconds)])


def bursts(session: zenoh.Session, endpoint: str, express: bool, count: int) -> dict:
    peer = _start_peer("sink", endpoint, express, 3.0 + count * 0.004)
    try:
        pubs = [_publisher(session, f"bench/burst/{i}", express) for i in range(PUBLISHERS)]
        deadline = time.monotonic() + 10.0
        while not all(p.matching_status.matching for p in pubs) and time.monotonic() < deadline:
            time.sleep(0.05)
        payload = b"x" * PAYLOAD
        thread0, process0 = time.thread_time(), time.process_time()
        for _ in range(count):
            for pub in pubs:
                pub.put(payload)
            time.sleep(0.001)
        puts = count * PUBLISHERS
        result = {"thread_us_per_put": 1e6 * (time.thread_time() - thread0) / puts,
                  "process_us_per_put": 1e6 * (time.process_time() - process0) / puts}
        for pub in pubs:
            pub.undeclare()
        return result
    finally:
        peer.wait()


def round_trips(session: zenoh.Session, endpoint: str, express: bool, count: int) -> dict:
    peer = _start_peer("echo", endpoint, express, 3.0 + count * 0.002)
    try:
        ping = _publisher(session, "bench/ping", express)
        answered = threading.Event()
        sub = session.declare_subscriber("bench/pong", lambda sample: answered.set())
        deadline = time.monotonic() + 10.0
        while not ping.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # the echo's own publisher routed too
        times = []
        for _ in range(count):
            answered.clear()
            start = time.perf_counter()
            ping.put(b"x" * 100)
            if answered.wait(1.0):
                times.append(time.perf_counter() - start)
        times.sort()
        sub.undeclare()
        ping.undeclare()
        return {"rtt_median_us": 1e6 * times[len(times) // 2], "rtt_p90_us": 1e6 * times[int(0.9 * len(times))],
                "answered": len(times)}
    finally:
        peer.wait()


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--peer":
        _peer(sys.argv[2], sys.argv[3], sys.argv[4] == "1", float(sys.argv[5]))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bursts", type=int, default=2000)
    parser.add_argument("--round-trips", type=int, default=3000)
    args = parser.parse_args()
    out = {}
    for express in (True, False):
        endpoint = free_loopback_endpoint()
        session = zenoh.open(_config("listen/endpoints", endpoint))
        try:
            result = {**bursts(session, endpoint, express, args.bursts),
                      **round_trips(session, endpoint, express, args.round_trips)}
        finally:
            session.close()
        out["express" if express else "batched"] = {k: round(v, 1) for k, v in result.items()}
        print(f"{'express' if express else 'batched'}: {result['thread_us_per_put']:.1f} us per put (main thread), "
              f"{result['process_us_per_put']:.1f} us (process); round trip median {result['rtt_median_us']:.0f} us, "
              f"p90 {result['rtt_p90_us']:.0f} us ({result['answered']} answered)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
