"""What mTLS and the ACL cost the servo round trip: plain TCP vs mutual TLS + default-deny ACL, one run.

The servo hop as the system does it, through the host's router (a real ``leadthrough router``
process): this process plays the plant (certificate ``plant``) and publishes a PlantState-sized
message on ``plant/state``; a child process plays the position controller (certificate
``position``) and answers each one on ``position/command``. Both are clients, so every message
passes the router (and, secured, its TLS links and ACL). The two setups take turns in
``--rounds`` blocks, so drift of the machine's load hits both alike.

Run: ``python -m bench.tls`` (prints; ``--readme`` also writes the figures into docs/benchmarks.md).
Target (issue 13): TLS costs at most 1.2 x the plain round trip.
"""

from __future__ import annotations

import argparse
import os
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from bench._readme import percentiles_us, update_readme
from contracts import Keys, PlantState
from leadthrough.sandbox import isolated_deploy, plain_tcp_source
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.runtime.session import session_config

ROUTER = """
import sys, time, zenoh
from services.common.deploy import load_deploy
from services.runtime.session import session_config
c = session_config(load_deploy(sys.argv[1]), "local", mode="router")
if sys.argv[2] == "no-acl":
    c.insert_json5("access_control", '{"enabled": false}')
with zenoh.open(c):
    while True:
        time.sleep(1.0)
"""


def _deploy(tmp: Path, setup: str) -> Path:
    """An isolated copy of single-host.yaml for ``setup``: plain TCP (``tcp``) or secured.

    Made just before its router starts: a port found free is only sure to stay free once bound."""
    src = DEPLOY_DIR / "single-host.yaml"
    if setup != "tcp":
        return isolated_deploy(src, tmp / setup, overrides={"security": {"certs": "certs", "create": True}})
    return isolated_deploy(plain_tcp_source(tmp, src), tmp / setup)


#: setup -> whether its router holds the deploy's ACL (``mtls`` tells the TLS cost from the ACL's)
SETUPS = {"tcp": False, "mtls": False, "mtls+acl": True}


class Rig:
    """A router (with or without the deploy's ACL), the pong process and this process's plant
    session for one deploy file (the clients hold no ACL: their router's applies)."""

    def __init__(self, deploy_path: Path, acl: bool) -> None:
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
        argv = [sys.executable, "-c", ROUTER, str(deploy_path), "acl" if acl else "no-acl"]
        self.router = subprocess.Popen(argv, stderr=subprocess.DEVNULL, env=env)
        time.sleep(1.5)
        self.pong = subprocess.Popen(
            [sys.executable, "-m", "bench._echo", str(deploy_path), "client"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        assert self.pong.stdout is not None
        assert self.pong.stdout.readline().strip() == b"ready", "pong did not start"
        keys = Keys(load_robot().name)
        conf = session_config(load_deploy(deploy_path), "local", mode="client", identity="plant")
        self.session = zenoh.open(conf)
        self.q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self.sub = self.session.declare_subscriber(keys.command, lambda m: self.q.put(m.payload.to_bytes()))
        self.pub = self.session.declare_publisher(
            keys.plant_state_servo,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self.payload = (
            PlantState(
                seq=123456, time=123.456, q=[0.123456, 1.234567], qd=[0.01, -0.02], force_raw=(1.5, -2.5), source="fmu"
            )
            .model_dump_json()
            .encode()
        )
        time.sleep(0.5)

    def round_trips(self, n: int) -> list[float]:
        """``n`` ping-pongs [s each]; the first 50 are discarded as warm-up."""
        out = []
        for i in range(n + 50):
            t0 = time.perf_counter()
            self.pub.put(self.payload)
            self.q.get(timeout=5.0)
            if i >= 50:
                out.append(time.perf_counter() - t0)
        return out

    def close(self) -> None:
        """Stop the pong, close the session, stop the router."""
        self.pub.put(b"stop")
        self.q.get(timeout=5.0)
        self.pong.wait(timeout=10)
        self.sub.undeclare()
        self.pub.undeclare()
        self.session.close()
        self.router.terminate()
        self.router.wait(timeout=10)


def measure(n: int, rounds: int) -> dict[str, list[float]]:
    """Round trips [s] per setup (``SETUPS``), in ``rounds`` alternating blocks of ``n``."""
    samples: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        rigs = {name: Rig(_deploy(Path(tmp), name), acl) for name, acl in SETUPS.items()}
        try:
            for _ in range(rounds):
                for name, rig in rigs.items():
                    samples.setdefault(name, []).extend(rig.round_trips(n))
        finally:
            for rig in rigs.values():
                rig.close()
    return samples


def main() -> None:
    """Measure both setups in alternating blocks; print median, p99 and the ratio."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=2000, help="round trips per block")
    ap.add_argument("--rounds", type=int, default=3, help="blocks per setup, alternating")
    ap.add_argument("--readme", action="store_true", help="also write the figures into docs/benchmarks.md")
    args = ap.parse_args()
    samples = measure(args.n, args.rounds)
    med = {k: percentiles_us(v) for k, v in samples.items()}
    lines = ["| link | median [µs] | p99 [µs] |", "| --- | ---: | ---: |"]
    for name, (m, p) in med.items():
        lines.append(f"| {name} | {m:.0f} | {p:.0f} |")
        print(f"servo round trip via router, {name:9s} median {m:7.1f} us   p99 {p:7.1f} us")
    r_med = med["mtls+acl"][0] / med["tcp"][0]
    r_p99 = med["mtls+acl"][1] / med["tcp"][1]
    r_tls = med["mtls"][0] / med["tcp"][0]
    verdict = "within" if r_med <= 1.2 else "OVER"
    print(f"ratio mtls+acl / tcp: median {r_med:.2f} x, p99 {r_p99:.2f} x ({verdict} the 1.2 x target)")
    print(f"ratio mtls (router without ACL) / tcp: median {r_tls:.2f} x")
    body = "\n".join(lines) + (
        f"\n\nRatio mTLS + ACL / plain TCP: median {r_med:.2f} ×, p99 {r_p99:.2f} × (target ≤ 1.2 ×); "
        f"mTLS alone (router without ACL) {r_tls:.2f} ×. "
        f"{args.rounds} alternating blocks of {args.n} round trips per setup, PlantState-sized JSON, both ends "
        f"clients of one router process. Load average during the run: {os.getloadavg()[0]:.1f}."
    )
    if args.readme:
        update_readme("tls", body)


if __name__ == "__main__":
    main()
