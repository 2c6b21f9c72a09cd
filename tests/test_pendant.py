"""The web teach pendant: its input rules, its hand, its ACL, and the real page in headless Chromium
against a real lockstep system (every service its own process, Zenoh over mTLS, the FMU).

The browser test needs Debian's chromium (``/usr/bin/chromium``, installed by ``make test``
where it may) and Playwright for Python (no browser download: it launches that binary).
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from contracts.graph import publication_keys, subscription_keys
from leadthrough.pendant import controls
from leadthrough.pendant.controls import HandReq, RateLimit, ReplayReq, StopReq, TeachReq, parse
from leadthrough.sandbox import ROOT, free_port, isolated_deploy, start_up, wait_for_line
from services.common import security
from services.common.config import DEPLOY_DIR
from services.operator.core import PendantHand
from services.plant.watchdog import CommandWatchdog
from tests.svc_util import read_standard

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


# ---------------------------------------------------------------------------------------- input rules
@pytest.mark.parametrize(
    "text",
    [
        '{"type": "hand", "x": NaN, "y": 0, "engaged": true}',
        '{"type": "hand", "x": 1e9, "y": 0, "engaged": true}',
        '{"type": "hand", "x": 0.1, "y": 0, "engaged": true, "force": 100}',  # unknown field
        '{"type": "hand", "x": "0.1", "y": 0, "engaged": true}',  # a string is not a number here
        '{"type": "teach", "action": "start", "name": "../../etc/passwd"}',
        '{"type": "teach", "action": "start", "name": ""}',
        '{"type": "teach", "action": "delete", "name": "a"}',
        '{"type": "replay", "name": "a", "speed": 100}',
        '{"type": "replay", "name": "a", "speed": 0}',
        '{"type": "supervisor", "on": "yes"}',
        '{"type": "motor", "torque": [60, 30]}',
        '{"type": "stop"' + " " * 600 + "}",  # too long
        "not json",
        "[]",
    ],
)
def test_hostile_requests_are_refused(text: str) -> None:
    assert parse(text) is None


def test_valid_requests_parse_exactly() -> None:
    assert parse('{"type": "stop"}') == StopReq(type="stop")
    assert parse('{"type": "hand", "x": 0.3, "y": -0.1, "engaged": true}') == HandReq(
        type="hand", x=0.3, y=-0.1, engaged=True
    )
    assert parse('{"type": "teach", "action": "start", "name": "path_1-a"}') == TeachReq(
        type="teach", action="start", name="path_1-a"
    )
    assert parse('{"type": "replay", "name": "p", "speed": 2.5}') == ReplayReq(type="replay", name="p", speed=2.5)


def test_rate_limit_allows_the_rate_and_refuses_a_flood() -> None:
    lim = RateLimit(rate=100.0, burst=10.0)
    t0 = 1000.0
    assert sum(lim.allow(t0) for _ in range(1000)) == 10  # a burst of 1000 at once: only the saved-up 10
    allowed = sum(lim.allow(t0 + i * 0.001) for i in range(1, 2001))  # 2 s at 1 kHz: ~100/s get through
    assert 190 <= allowed <= 211
    with pytest.raises(ValueError):
        RateLimit(rate=math.nan)
    assert controls.MAX_MESSAGE_BYTES < 4096  # below uvicorn's frame limit: ours decides


# ---------------------------------------------------------------------------------------- the pendant's hand
def test_pendant_hand_grips_at_the_tool_and_follows_bounded() -> None:
    h = PendantHand(max_speed=0.5, max_reach=0.04, stale_after=0.3)
    tool = (0.4, 0.2)
    out = h.step(1.0, tool, (0.1, 0.5), True, 1.0)  # a target far away: the grip is at the tool
    assert out.engaged and out.anchor == tool and out.velocity == (0.0, 0.0)
    for k in range(1, 200):
        out = h.step(1.0 + 0.005 * k, tool, (0.1, 0.5), True, 1.0 + 0.005 * k)
        d = math.hypot(out.anchor[0] - tool[0], out.anchor[1] - tool[1])
        assert d <= 0.04 + 1e-12  # never further ahead of the tool than max_reach (bounded force)
        assert math.hypot(*out.velocity) <= 0.5 + 1e-9  # never faster than max_speed
    assert d == pytest.approx(0.04)
    # a stale target, a released button, a NaN: the hand lets go at the tool
    assert not h.step(3.0, tool, (0.1, 0.5), True, 2.0).engaged
    h.step(3.1, tool, (0.1, 0.5), True, 3.1)
    assert not h.step(3.2, tool, (0.1, 0.5), False, 3.2).engaged
    h.step(3.3, tool, (0.1, 0.5), True, 3.3)
    off = h.step(3.4, tool, (math.nan, 0.5), True, 3.4)
    assert not off.engaged and off.anchor == tool


def test_stop_latches_torque_off_and_brake() -> None:
    wd = CommandWatchdog(2, 0.01)
    wd.accept(1, 0.0, (5.0, 1.0), True, False)
    assert wd.decide(0.001)[0].enable
    assert wd.stop() and not wd.stop()  # latched once
    wd.accept(2, 0.002, (5.0, 1.0), True, False)  # later commands change nothing
    act, stale = wd.decide(0.002)
    assert (act.torque, act.enable, act.brake, stale) == ((0.0, 0.0), False, True, False)


# ---------------------------------------------------------------------------------------- least privilege
def test_pendant_acl_is_least_privilege() -> None:
    pubs = set(publication_keys("pendant"))
    assert pubs == {
        "pendant/stop",
        "pendant/hand",
        "pendant/teach",
        "pendant/supervisor",
        "events/pendant",
        "stats/pendant",
    }
    subs = set(subscription_keys("pendant"))
    assert "position/command" not in subs and "plant/state/servo" not in subs  # nothing at the servo rate
    assert {"plant/state/chain", "supervisor/damping", "sensor/force", "stats/plant", "events/supervisor"} <= subs
    acl = security.acl("leadthrough/fum_scara", ["local"])
    ids = next(p["rules"] for p in acl["policies"] if p["subjects"] == ["pendant"])
    puts = {
        k
        for r in acl["rules"]
        if r["id"] in ids and "put" in r["messages"] and r["flows"] == ["ingress"]
        for k in r["key_exprs"]
    }
    assert puts == {f"leadthrough/fum_scara/{k}" for k in pubs}
    # the pendant has its own certificate
    assert "pendant" in security.identities({"local": ["127.0.0.1"]})


# ---------------------------------------------------------------------------------------- the real page
def _playwright() -> Any:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[dev]')")
    if not CHROMIUM.is_file():
        pytest.skip("no /usr/bin/chromium (apt-get install chromium; make test installs it as root)")
    return sync_playwright


class Pendant:
    """``leadthrough pendant`` as a child process, its stderr collected."""

    def __init__(self, deploy: Path, port: int, work: Path, taught: Path, *extra: str) -> None:
        exe = Path(sys.executable).with_name("leadthrough")
        self.proc = subprocess.Popen(
            [
                str(exe),
                "pendant",
                str(deploy),
                "--port",
                str(port),
                "--work",
                str(work),
                "--taught",
                str(taught),
                *extra,
            ],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())

    @property
    def sign_in_url(self) -> str:
        """The URL carrying the start's token, as printed (after ``[pendant] http://`` came)."""
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            for line in self.lines:
                if "?token=" in line:
                    return line.split(": ", 1)[1].strip()
            time.sleep(0.05)
        raise AssertionError(f"no sign-in URL printed: {self.lines}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def _state(page: Any) -> dict[str, Any]:
    s: dict[str, Any] = page.evaluate("() => window.pendant.state")
    return s


#: the browser shares this 2-core machine with the system it watches: it runs niced, as a
#: browser on the robot's own host should (on a cell it belongs on the teaching PC), so the
#: services, at normal priority in lockstep, are not kept waiting for a core by its rendering
BROWSER_NICE = 10


def _nice_browser(nice: int) -> None:
    """Run every Chromium process this test started at niceness ``nice`` (at least)."""
    me = os.getpid()

    def parent(pid: int) -> int:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])

    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        pid = int(name)
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                exe = f.read().split(b"\0", 1)[0]
            if b"chrom" not in exe:
                continue
            up = pid
            while up > 1 and up != me:
                up = parent(up)
            if up != me:
                continue
            for tid in (int(t) for t in os.listdir(f"/proc/{pid}/task")):  # niceness is per thread on Linux
                if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                    os.setpriority(os.PRIO_PROCESS, tid, nice)
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile


@pytest.mark.slow
def test_pendant_page_guides_teaches_replays_and_stops(tmp_path: Path) -> None:
    """The page in headless Chromium: live values change while the mouse guides; teach and
    replay through the buttons (an MCAP appears, the arm moves); the stop button brakes the
    arm within 20 ms of plant time."""
    sync_playwright = _playwright()
    # servo: process: the round trip paces the lockstep run near real time; with the servo in
    # the plant's process lockstep runs flat out (~1.6x real time) and takes both cores from
    # the niced browser, which then draws below 30 fps on this 2-core machine
    deploy = isolated_deploy(DEPLOY_DIR / "single-host.yaml", tmp_path, mode="lockstep", overrides={"servo": "process"})
    rec = tmp_path / "run.mcap"
    run = start_up(
        deploy, "--duration", "300", "--record", str(rec), "--scenario", "hands_off", "--state-dir", str(tmp_path / "s")
    )
    port = free_port()
    pendant: Pendant | None = None
    try:
        assert run.wait_for("started local/plant", 30), run.text
        pendant = Pendant(deploy, port, tmp_path / "pendant", tmp_path / "taught")
        assert wait_for_line(pendant.lines, pendant.proc, "[pendant] http://", 30), pendant.lines
        with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
            ctx = p.chromium.launch_persistent_context(
                profile,
                executable_path=str(CHROMIUM),
                args=FLAGS,
                headless=True,
                viewport={"width": 1440, "height": 780},
                has_touch=True,
            )
            _nice_browser(BROWSER_NICE)
            page = ctx.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(pendant.sign_in_url)
            _nice_browser(BROWSER_NICE)  # the page's renderer, started by new_page
            page.wait_for_function(
                "() => window.pendant.state && window.pendant.state.force && !window.pendant.state.force.taring",
                timeout=60_000,
            )
            # ----- live: the state keeps coming, every service is there
            s0 = _state(page)
            time.sleep(1.0)
            s1 = _state(page)
            deadline = time.monotonic() + 10  # (a loaded machine can hold lockstep back for a while)
            while s1["t"] <= s0["t"] and time.monotonic() < deadline:
                time.sleep(0.1)
                s1 = _state(page)
            assert s1["t"] > s0["t"], "the state does not advance"
            assert {r["service"] for r in s1["health"] if r["live"]} >= {"plant", "sensor", "supervisor", "impedance"}
            # ----- teach: start recording, guide with the mouse, stop
            page.click("#teach-start")
            page.wait_for_function("() => window.pendant.state.teaching.active !== ''", timeout=10_000)
            box = page.locator("#ws").bounding_box()
            cfg = page.evaluate("() => window.pendant.config")
            k = (640 / 2 - 20) / (cfg["links"][0] + cfg["links"][1] + 0.02) * box["width"] / 640

            def px(x: float, y: float) -> tuple[float, float]:
                return box["x"] + box["width"] / 2 + x * k, box["y"] + box["height"] / 2 - y * k

            x0, y0 = s1["ee"]
            kappa0 = s1["damping"]["kappa"]
            page.mouse.move(*px(x0, y0))
            f0, u0, w0 = page.evaluate("() => [window.pendant.draws, window.pendant.updates, performance.now()]")
            page.mouse.down()
            seen: list[dict[str, Any]] = []
            ux, uy = x0 / math.hypot(x0, y0), y0 / math.hypot(x0, y0)
            for i in range(1, 101):  # 11 cm outwards, into the singular zone, over ~3 s
                page.mouse.move(*px(x0 + 0.0011 * i * ux, y0 + 0.0011 * i * uy))
                time.sleep(0.03)
                seen.append(_state(page))
            # lockstep runs as fast as the machine lets it, below real time on a loaded one, so
            # the arm may still lag the cursor by centimetres: hold the button at the end of the
            # sweep until the arm is heavy or has caught up (judged by the states, not the clock)
            xe, ye = x0 + 0.11 * ux, y0 + 0.11 * uy
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                time.sleep(0.03)
                s = _state(page)
                seen.append(s)
                if s["damping"]["b_c"] > 10.0 or math.hypot(s["ee"][0] - xe, s["ee"][1] - ye) < 0.01:
                    break
            time.sleep(0.5)
            f1, u1, w1 = page.evaluate("() => [window.pendant.draws, window.pendant.updates, performance.now()]")
            fps, sps = 1e3 * (f1 - f0) / (w1 - w0), 1e3 * (u1 - u0) / (w1 - w0)
            print(f"page while guiding: {fps:.0f} redraws/s, {sps:.0f} states/s")
            # the page keeps redrawing while live (every display frame: 60 fps on a quiet machine).
            # Its frame rate is the browser's share of a CPU the lockstep system runs flat out
            # on, so it is measured by bench/pendant.py, not asserted here
            assert fps >= 10, f"{fps:.1f} redraws/s"
            assert sps >= 20, f"{sps:.1f} states/s"
            s2 = _state(page)
            page.screenshot(path=str(tmp_path / "pendant.png"))  # guiding, while teaching
            page.mouse.up()
            assert any(s["status"]["enabling"] for s in seen), "the mouse button is the enabling switch"
            assert math.hypot(s2["ee"][0] - x0, s2["ee"][1] - y0) > 0.05, (s1["ee"], s2["ee"])
            assert max(s["tool_speed"] for s in seen) > 0.01
            assert abs(s2["damping"]["kappa"] - kappa0) > 0.01
            lowest = min(seen, key=lambda s: s["damping"]["kappa"])
            assert max(s["damping"]["b_c"] for s in seen) > 10.0, (
                "the supervisor made the arm heavier",
                {"kappa0": kappa0, "lowest": lowest["damping"], "at": lowest["ee"], "target": (xe, ye)},
                {"plant_time": (s1["t"], s2["t"]), "ee": (s1["ee"], s2["ee"])},
            )
            time.sleep(1.0)
            page.click("#teach-stop")
            page.wait_for_function("() => window.pendant.state.teaching.paths.length > 0", timeout=10_000)
            taught = tmp_path / "taught" / "path1.mcap"
            assert taught.is_file()
            held = [m for t, m in read_standard(taught) if t.endswith("/plant/state") and m["status"]["enabling"]]
            assert len(held) > 1000, "the taught path holds the guided motion"
            # ----- replay: hold the button until the path is done; the arm moves back to its start
            before = _state(page)["ee"]
            page.locator("#replay").hover()
            page.mouse.down()
            path: list[tuple[float, float]] = []
            deadline = time.monotonic() + 150  # lockstep on a loaded machine can run well below real time
            while time.monotonic() < deadline:
                s = _state(page)
                path.append((s["ee"][0], s["ee"][1]))
                if not s["replay"]["active"] and s["replay"]["note"].endswith("done"):
                    break
                time.sleep(0.05)
            page.mouse.up()
            assert _state(page)["replay"]["note"].endswith("done"), _state(page)["replay"]
            far = max(math.hypot(x - before[0], y - before[1]) for x, y in path)
            assert far > 0.05, "the replay moved the arm back along the taught path"
            end = path[-1]
            assert math.hypot(end[0] - s2["ee"][0], end[1] - s2["ee"][1]) < 0.01, "and ended where teaching ended"
            # ----- the baseline, switched while nobody guides, clearly marked; and back
            assert _state(page)["supervised"] is True
            page.click("#sup-off")
            page.wait_for_function("() => window.pendant.state.supervised === false", timeout=15_000)
            banner = "() => document.querySelector('#mode-banner').innerText.includes('BASELINE')"
            page.wait_for_function(banner, timeout=5_000)  # drawn on the next frame
            page.click("#sup-on")
            page.wait_for_function("() => window.pendant.state.supervised === true", timeout=15_000)
            # ----- stop while guiding: a touch on the stop button while the mouse holds the handle
            s3 = _state(page)
            page.mouse.move(*px(*s3["ee"]))
            page.mouse.down()
            x3, y3 = s3["ee"]
            for i in range(1, 31):  # inwards, away from the singularity: the arm moves freely
                page.mouse.move(*px(x3 - 0.002 * i * ux, y3 - 0.002 * i * uy))
                time.sleep(0.03)
            # stop while the arm moves (judged by the states: a loaded machine runs lockstep
            # behind the cursor), the cursor still leading it inwards
            deadline, i = time.monotonic() + 30, 30
            while _state(page)["tool_speed"] < 0.03 and time.monotonic() < deadline and i < 60:
                i += 1
                page.mouse.move(*px(x3 - 0.002 * i * ux, y3 - 0.002 * i * uy))
                time.sleep(0.05)
            # the cursor leads the arm by 6 cm more: the hand spring keeps the arm moving for a
            # few tenths of a second of plant time, however late the page's view of it is
            i += 30
            page.mouse.move(*px(x3 - 0.002 * i * ux, y3 - 0.002 * i * uy))
            sb = page.locator("#stop").bounding_box()
            page.touchscreen.tap(sb["x"] + sb["width"] / 2, sb["y"] + sb["height"] / 2)
            page.wait_for_function("() => window.pendant.state.status.estop", timeout=5_000)
            print("pendant's own loop:", next(r for r in _state(page)["health"] if r["service"] == "pendant"))
            page.mouse.up()
            time.sleep(0.5)
            shot = os.environ.get("LEADTHROUGH_PENDANT_SCREENSHOT")
            if shot:
                shutil.copy(tmp_path / "pendant.png", shot)
            assert not errors, errors
            ctx.close()
    finally:
        if pendant is not None:
            pendant.stop()
            print("\n".join(pendant.lines))  # shown when the test fails
        if run.proc.poll() is None:
            run.proc.send_signal(signal.SIGTERM)  # a clean stop: the recorder finishes the file
            run.wait(30)
        run.kill_all()
    # ----- in the recording: the brake came within 20 ms of plant time of the stop request
    msgs = list(read_standard(rec))
    stop = next(m for t, m in msgs if t.endswith("/pendant/stop"))
    states = [m for t, m in msgs if t.endswith("/plant/state")]
    moving = [s for s in states if stop["time"] - 0.05 <= s["time"] < stop["time"]]
    assert max(math.hypot(*s["truth"]["qd"]) for s in moving) > 0.02, "the arm was moving when stopped"
    braked = next(s for s in states if s["time"] >= stop["time"] and s["applied"]["brake"])
    assert braked["time"] - stop["time"] <= 0.020, braked["time"] - stop["time"]
    print(f"braked {1e3 * (braked['time'] - stop['time']):.1f} ms of plant time after the stop request")
    assert all(s["status"]["estop"] for s in states if s["time"] > braked["time"])
    later = [s for s in states if s["time"] >= braked["time"] + 0.2]  # at rest: below 5 mrad/s (~3 mm/s)
    assert later and max(math.hypot(*s["truth"]["qd"]) for s in later) < 5e-3, "the arm is braked to rest"
    laws = [m["detail"] for t, m in msgs if t.endswith("/events/impedance") and "impedance law" in m["detail"]]
    assert len(laws) == 2 and "baseline" in laws[0] and "supervised" in laws[1], laws
