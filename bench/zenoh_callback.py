"""What receiving a sample costs a subscriber whose callback runs on its own Python thread or on zenoh's.

    python bench/zenoh_callback.py [--bursts 2000] [--round-trips 3000] [--repeats 3]

Two processes on a loopback endpoint. The subscriber's callback is what the deploy processes' are:
decode-sized work (bytes of the payload) and a notify. It is given as a plain function (zenoh-python's
default, `indirect=True`: each sample is handed to a Python thread of zenoh's) and as
`zenoh.handlers.Callback(f, indirect=False)` (run on zenoh's receiving thread, which takes the GIL
for each sample). The deploy processes keep the default: it measured cheaper (docs/benchmarks.md).

- bursts: the publisher puts 5 samples of 700 bytes, then sleeps 1 ms (a bridge tick's odom, tf,
  clock and camera samples), `--bursts` times. Printed: the subscriber process's CPU time per sample.
- round trips: one 100-byte sample to an echo process and back, one at a time (a clock tick and
  the command it releases): the median and p90.

Both are run `--repeats` times, alternating the two kinds, and printed as min-max over the repeats.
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
KINDS = ("thread", "direct", "drain")  # indirect=True (the default), indirect=False, channels drained


def _config(key: str, endpoint: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5(key, json.dumps([endpoint]))
    return config


def _publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def _handler(kind: str, callback):
    return zenoh.handlers.Callback(callback, indirect=False) if kind == "direct" else callback


def _peer(role: str, endpoint: str, kind: str, expected: int) -> None:
    """The other process: take the bursts ("sink", prints its CPU time) or echo each ping."""
    session = zenoh.open(_config("connect/endpoints", endpoint))
    try:
        done = threading.Event()
        if role == "sink":
            received = [0]
            woken = threading.Condition()
            started = []

            def take(payload: bytes) -> None:  # the work of a callback: the bytes, a counter
                if not started:
                    started.append(time.process_time())
                received[0] += len(payload) > 0

            def on_sample(sample: zenoh.Sample) -> None:
                with woken:
                    take(sample.payload.to_bytes())
                    woken.notify_all()
                    if received[0] >= expected:
                        done.set()

            keys = [f"bench/burst/{i}" for i in range(PUBLISHERS)]  # the last is the burst's clock
            if kind == "drain":
                rings = [session.declare_subscriber(k, zenoh.handlers.RingChannel(64)) for k in keys[:-1]]
                ticks = [0]

                def on_clock(sample: zenoh.Sample) -> None:
                    with woken:
                        ticks[0] += 1
                        woken.notify_all()

                subs = [*rings, session.declare_subscriber(keys[-1], on_clock)]
                print("ready", flush=True)
                seen, deadline = 0, time.monotonic() + 60.0
                while received[0] < expected and time.monotonic() < deadline:
                    with woken:
                        while ticks[0] == seen and time.monotonic() < deadline:
                            woken.wait(0.5)
                        seen = ticks[0]
                        take(b"c")
                    for ring in rings:  # the control thread drains the samples that came before the clock
                        while (sample := ring.try_recv()) is not None:
                            take(sample.payload.to_bytes())
            else:
                subs = [session.declare_subscriber(k, _handler(kind, on_sample)) for k in keys]
                print("ready", flush=True)
                done.wait(60.0)
            cpu = time.process_time() - started[0] if started else float("nan")
            print(json.dumps({"received": received[0], "cpu_s": cpu}), flush=True)
            for sub in subs:
                sub.undeclare()
            return
        else:
            pong = _publisher(session, "bench/pong")
            sub = session.declare_subscriber("bench/ping", _handler(kind, lambda s: pong.put(s.payload.to_bytes())))
            print("ready", flush=True)
            done.wait(3.0 + expected * 0.002)
            sub.undeclare()
    finally:
        session.close()


def _start_peer(role: str, endpoint: str, kind: str, expected: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, __file__, "--peer", role, endpoint, kind, str(expected)],
                            stdout=subprocess.PIPE, text=True)
    proc.stdout.readline()  # "ready"
    return proc


def bursts(session: zenoh.Session, endpoint: str, kind: str, count: int) -> dict:
    peer = _start_peer("sink", endpoint, kind, count * PUBLISHERS)
    pubs = [_publisher(session, f"bench/burst/{i}") for i in range(PUBLISHERS)]
    deadline = time.monotonic() + 10.0
    while not all(p.matching_status.matching for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.05)
    payload = b"x" * PAYLOAD
    for _ in range(count):
        for pub in pubs:
            pub.put(payload)
        time.sleep(0.001)
    out = json.loads(peer.stdout.readline())
    peer.wait()
    for pub in pubs:
        pub.undeclare()
    return {"subscriber_us_per_sample": 1e6 * out["cpu_s"] / max(out["received"], 1), "received": out["received"]}


def round_trips(session: zenoh.Session, endpoint: str, kind: str, count: int) -> dict:
    peer = _start_peer("echo", endpoint, kind, count)
    try:
        ping = _publisher(session, "bench/ping")
        answered = threading.Event()
        sub = session.declare_subscriber("bench/pong", _handler(kind, lambda sample: answered.set()))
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
        return {"rtt_median_us": 1e6 * times[len(times) // 2], "rtt_p90_us": 1e6 * times[int(0.9 * len(times))]}
    finally:
        peer.wait()


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--peer":
        _peer(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bursts", type=int, default=2000)
    parser.add_argument("--round-trips", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {kind: [] for kind in KINDS}
    for _ in range(args.repeats):
        for kind in KINDS:
            endpoint = free_loopback_endpoint()
            session = zenoh.open(_config("listen/endpoints", endpoint))
            try:
                runs[kind].append({**bursts(session, endpoint, kind, args.bursts),
                                   **round_trips(session, endpoint, kind, args.round_trips)})
            finally:
                session.close()
    out = {}
    for kind in KINDS:
        spans = {k: (min(r[k] for r in runs[kind]), max(r[k] for r in runs[kind]))
                 for k in ("subscriber_us_per_sample", "rtt_median_us", "rtt_p90_us")}
        out[kind] = {k: [round(lo, 1), round(hi, 1)] for k, (lo, hi) in spans.items()}
        s, m, p = spans["subscriber_us_per_sample"], spans["rtt_median_us"], spans["rtt_p90_us"]
        print(f"{kind:6s}: {s[0]:.1f}-{s[1]:.1f} us of subscriber CPU per sample; round trip median "
              f"{m[0]:.0f}-{m[1]:.0f} us, p90 {p[0]:.0f}-{p[1]:.0f} us ({args.repeats} repeats)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
