"""The pendant's sign-in and roles, and the senders it believes, against the real system.

Unit tests of the rules (:mod:`leadthrough.pendant.auth`), then attacks on a running lockstep
system (every service its own process, Zenoh over mTLS, the FMU) with ``leadthrough pendant``
beside it, from outside: a script with no credential (no cookie, no Origin header, as the issue's
attack), a wrong token until the limit, a viewer's session asking for more than STOP, and forged
"taught path" Events on the bus (on the sensor's key with its certificate; on the recorder's key
naming a file outside the recorder's folder). Each is refused and counted, and the arm moves
less than 1 mm. Last, the page in headless Chromium: without the token only the sign-in form;
signed in as a viewer every control but STOP is disabled, and STOP brakes.
"""

from __future__ import annotations

import http.cookiejar
import json
import math
import signal
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from contracts import Event, Keys
from leadthrough.pendant.auth import (
    Auth,
    FailureLimit,
    Role,
    User,
    check_password,
    hash_password,
    load_users,
    refusal,
    write_user,
)
from leadthrough.pendant.controls import HandReq, ReleaseReq, ReplayReq, Request, StopReq, SupervisorReq, TeachReq
from leadthrough.sandbox import UpRun, free_port, isolated_deploy, start_up, wait_for_line
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from tests.svc_util import read_standard
from tests.test_pendant import CHROMIUM, FLAGS, Pendant, _playwright
from tests.test_security import _attacker_config

KEYS = Keys(load_robot().name)
PASSWORD = "correct horse battery"


# ---------------------------------------------------------------------------------------- the rules
def test_roles_allow_what_the_issue_says() -> None:
    stop = StopReq(type="stop")
    hand = HandReq(type="hand", x=0.3, y=0.1, engaged=True)
    teach = TeachReq(type="teach", action="start")
    slow, fast = ReplayReq(type="replay", name="p", speed=1.0), ReplayReq(type="replay", name="p", speed=1.5)
    sup = SupervisorReq(type="supervisor", on=False)
    release = ReleaseReq(type="release")
    allowed: dict[Role, set[Request]] = {
        "viewer": {stop},
        "operator": {stop, hand, teach, slow, release},
        "engineer": {stop, hand, teach, slow, fast, sup, release},
    }
    for role, ok in allowed.items():
        for req in (stop, hand, teach, slow, fast, sup, release):
            assert (refusal(role, req) is None) == (req in ok), (role, req)


def test_passwords_are_salted_scrypt_and_checked() -> None:
    h1, h2 = hash_password(PASSWORD), hash_password(PASSWORD)
    assert h1 != h2 and h1.startswith("scrypt$")
    assert check_password(PASSWORD, h1) and not check_password(PASSWORD + "x", h1)
    for bad in ("", "scrypt$", "md5$1$2$3$4$5", "scrypt$1073741824$8$1$AAAA$AAAA", "scrypt$x$8$1$AAAA$AAAA"):
        assert not check_password(PASSWORD, bad)


def test_password_file_is_private_and_well_formed(tmp_path: Path) -> None:
    f = tmp_path / "users"
    write_user(f, "vera", "viewer", PASSWORD)
    write_user(f, "otto", "operator", PASSWORD)
    write_user(f, "vera", "engineer", PASSWORD)  # replaced, not added
    assert f.stat().st_mode & 0o777 == 0o600
    users = load_users(f)
    assert {u: users[u].role for u in users} == {"otto": "operator", "vera": "engineer"}
    f.chmod(0o644)
    with pytest.raises(ValueError, match="chmod 600"):
        load_users(f)
    f.chmod(0o600)
    f.write_text("vera:root:scrypt$1\n")
    with pytest.raises(ValueError, match=r"users:1: expected name:role"):
        load_users(f)


def test_sign_in_failures_are_limited_per_client_and_in_all() -> None:
    lim = FailureLimit(per_client=3, total=5, window=60.0)
    for _ in range(3):
        assert not lim.blocked("a", 0.0)
        lim.failed("a", 0.0)
    assert lim.blocked("a", 1.0) and not lim.blocked("b", 1.0)
    lim.failed("b", 1.0)
    lim.failed("c", 1.0)
    assert lim.blocked("d", 2.0)  # five in all: everybody waits
    assert not lim.blocked("a", 62.0)  # the window moved on


def test_token_sign_in_and_the_limit() -> None:
    auth = Auth("s3cret-token", "operator")
    sid, why = auth.sign_in("1.2.3.4", token="wrong")
    assert sid is None and why == "wrong token"
    sid, _ = auth.sign_in("1.2.3.4", token="s3cret-token")
    assert sid is not None
    s = auth.session(sid)
    assert s is not None and s.role == "operator"
    assert auth.session(sid + "x") is None and auth.session("") is None and auth.session(None) is None
    auth.users = {"vera": User("vera", "viewer", hash_password(PASSWORD))}
    for _ in range(5):
        assert auth.sign_in("5.6.7.8", user="vera", password="guess")[1] == "wrong user or password"
    sid, why = auth.sign_in("5.6.7.8", user="vera", password=PASSWORD)  # right, but over the limit: not even checked
    assert sid is None and "too many" in why
    assert auth.sign_in("9.9.9.9", user="vera", password=PASSWORD)[0] is not None  # another address may
    for _ in range(50):  # wrong tokens lock nobody out: the console's URL still signs in
        assert auth.sign_in("5.6.7.8", token="guess")[0] is None
    assert auth.sign_in("5.6.7.8", token="s3cret-token")[0] is not None
    auth.sign_out(auth.sign_in("1.2.3.4", token="s3cret-token")[0])
    with pytest.raises(ValueError, match="no way to sign in"):
        Auth(None, "viewer")


# ---------------------------------------------------------------------------------------- the running system
@dataclass
class Cell:
    """A running lockstep system with the pendant beside it."""

    run: UpRun
    pendant: Pendant
    base: str
    deploy: Path
    rec: Path
    taught: Path
    token_url: str


class Client:
    """A script's HTTP client of the pendant, with its own cookie jar."""

    def __init__(self, base: str) -> None:
        self.base = base
        self.jar = http.cookiejar.CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(self.jar))

    def get(self, path: str) -> tuple[int, str]:
        try:
            with self.opener.open(self.base + path, timeout=10) as r:
                return r.status, r.read().decode()
        except urllib.error.HTTPError as e:
            return e.code, e.read().decode()

    def post(self, path: str, form: dict[str, str]) -> tuple[int, str]:
        data = urllib.parse.urlencode(form).encode()
        try:
            with self.opener.open(urllib.request.Request(self.base + path, data=data), timeout=10) as r:
                return r.status, r.read().decode()
        except urllib.error.HTTPError as e:
            return e.code, e.read().decode()

    def cookie(self) -> str:
        return "; ".join(f"{c.name}={c.value}" for c in self.jar)

    def state(self) -> dict[str, Any]:
        code, text = self.get("/api/state")
        assert code == 200, (code, text)
        out: dict[str, Any] = json.loads(text)
        return out


def _ee(st: dict[str, Any]) -> tuple[float, float]:
    x, y = st["ee"]
    return float(x), float(y)


def _moved(a: dict[str, Any], b: dict[str, Any]) -> float:
    (x0, y0), (x1, y1) = _ee(a), _ee(b)
    return math.hypot(x1 - x0, y1 - y0)


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    tmp = tmp_path_factory.mktemp("pendant-auth")
    deploy = isolated_deploy(DEPLOY_DIR / "single-host.yaml", tmp, mode="lockstep", overrides={"servo": "process"})
    rec = tmp / "run.mcap"
    users = tmp / "users"
    write_user(users, "vera", "viewer", PASSWORD)
    write_user(users, "otto", "operator", PASSWORD)
    run = start_up(
        deploy, "--duration", "600", "--record", str(rec), "--scenario", "hands_off", "--state-dir", str(tmp / "s")
    )
    port = free_port()
    pendant: Pendant | None = None
    try:
        assert run.wait_for("started local/plant", 30), run.text
        pendant = Pendant(deploy, port, tmp / "pendant", tmp / "taught", "--users", str(users))
        assert wait_for_line(pendant.lines, pendant.proc, "[pendant] http://", 30), pendant.lines
        base = f"http://127.0.0.1:{port}"
        c = Client(base)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # the web server's thread may not listen yet
            try:
                urllib.request.urlopen(base + "/", timeout=2).close()
                break
            except urllib.error.URLError:
                time.sleep(0.1)
        assert c.get("/?token=" + pendant.sign_in_url.split("?token=", 1)[1])[0] == 200
        deadline = time.monotonic() + 60
        while not c.state().get("connected") and time.monotonic() < deadline:
            time.sleep(0.2)
        assert c.state()["connected"], "the pendant never saw the plant"
        yield Cell(run, pendant, base, deploy, rec, tmp / "taught", pendant.sign_in_url)
    finally:
        if pendant is not None:
            pendant.stop()
            print("\n".join(pendant.lines))
        if run.proc.poll() is None:
            run.proc.send_signal(signal.SIGTERM)
            run.wait(30)
        run.kill_all()


def _engineer(cell: Cell) -> Client:
    c = Client(cell.base)
    code, _ = c.get("/?token=" + cell.token_url.split("?token=", 1)[1])
    assert code == 200
    return c


def _ws(cell: Cell, cookie: str | None, origin: bool = True) -> Any:
    headers = {"Cookie": cookie} if cookie else {}
    return connect(
        cell.base.replace("http", "ws") + "/ws",
        additional_headers=headers,
        origin=cell.base if origin else None,  # type: ignore[arg-type]
        open_timeout=10,
    )


def test_no_credential_gets_only_the_sign_in_form(cell: Cell) -> None:
    """The issue's attack: a local script, no credential, no Origin header."""
    eng = _engineer(cell)
    before = eng.state()
    refused0 = before["access_refused"]
    anon = Client(cell.base)
    code, page = anon.get("/")
    assert code == 200 and 'id="signin"' in page and "pendant.js" not in page
    for path in ("/api/state", "/api/config", "/static/pendant.js", "/static/index.html"):
        assert anon.get(path)[0] == 401, path
    for origin in (False, True):  # a script (no Origin), and a page of this origin without the cookie
        with pytest.raises(InvalidStatus) as refused:
            _ws(cell, None, origin=origin)
        assert refused.value.response.status_code == 403
    for _ in range(3):  # a cookie that is no session
        with pytest.raises(InvalidStatus):
            _ws(cell, "leadthrough_pendant=forged")
    time.sleep(1.0)
    after = eng.state()
    assert after["supervised"] is True
    assert after["access_refused"] >= refused0 + 5
    assert _moved(before, after) < 1e-3


def test_wrong_credentials_are_refused_and_counted(cell: Cell) -> None:
    eng = _engineer(cell)
    refused0 = eng.state()["access_refused"]
    c = Client(cell.base)
    assert c.get("/?token=guess")[0] == 401
    assert c.post("/login", {"user": "vera", "password": "wrong"})[0] == 401
    assert c.post("/login", {"user": "nobody", "password": PASSWORD})[0] == 401
    assert c.get("/api/state")[0] == 401
    time.sleep(0.3)
    assert eng.state()["access_refused"] >= refused0 + 3


def test_forged_taught_paths_are_not_offered(cell: Cell) -> None:
    """A holder of the sensor's certificate claims, on its own key, to be the recorder; the
    recorder's key names a file outside the recorder's folder: neither is offered for replay."""
    deploy = load_deploy(cell.deploy)
    certs = deploy.certs_dir
    evil = cell.taught.parent / "evil.mcap"
    evil.write_bytes(b"")
    eng = _engineer(cell)
    for who in ("sensor", "recorder"):
        with zenoh.open(_attacker_config(deploy, who, certs)) as s:
            time.sleep(1.0)
            for seq in range(1, 6):
                ev = Event(seq=seq, time=0.0, kind="stopped", service="recorder", detail=f"taught path {evil}")
                s.put(KEYS.events(who), ev.model_dump_json())
                time.sleep(0.05)
            time.sleep(1.0)
    st = eng.state()
    assert st["teaching"]["paths"] == [], st["teaching"]
    assert "outside" in st["replay"]["note"], st["replay"]  # the recorder's key, a file outside its folder
    pendant = next(r for r in st["health"] if r["service"] == "pendant")
    assert pendant["dropped"] >= 5, pendant  # the sensor's key, claiming to be the recorder


def test_signing_out_closes_the_page_s_websocket(cell: Cell) -> None:
    """A session that ends (signed out, or past its time) takes its connected pages with it:
    they do not go on as if STOP still worked with nobody signed in."""
    otto = Client(cell.base)
    assert otto.post("/login", {"user": "otto", "password": PASSWORD})[0] == 200
    cookie = otto.cookie()
    with _ws(cell, cookie) as ws:
        assert json.loads(ws.recv(timeout=10))["role"] == "operator"
        assert otto.post("/logout", {})[0] == 200  # back to the sign-in form
        t0 = time.monotonic()
        with pytest.raises(ConnectionClosed) as closed:
            while time.monotonic() - t0 < 5:
                ws.recv(timeout=5)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
        assert time.monotonic() - t0 < 3.0
    with pytest.raises(InvalidStatus):
        _ws(cell, cookie)


def test_viewer_may_only_stop(cell: Cell) -> None:
    eng = _engineer(cell)
    before = eng.state()
    assert not before["status"]["estop"]
    refused0 = before["access_refused"]
    vera = Client(cell.base)
    code, page = vera.post("/login", {"user": "vera", "password": PASSWORD})
    assert code == 200 and "pendant.js" in page
    with _ws(cell, vera.cookie()) as ws:
        first = json.loads(ws.recv(timeout=10))
        assert first["role"] == "viewer" and first["user"] == "vera"
        refusals: list[str] = []
        for req in (
            {"type": "supervisor", "on": False},
            {"type": "hand", "x": 0.3, "y": 0.3, "engaged": True},
            {"type": "teach", "action": "start", "name": "v"},
            {"type": "replay", "name": "p", "speed": 1.0},
        ):
            ws.send(json.dumps(req))
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                msg = json.loads(ws.recv(timeout=5))
                if "refused" in msg:
                    refusals.append(msg["refused"])
                    break
        assert len(refusals) == 4 and all("(this page is viewer)" in r for r in refusals), refusals
        time.sleep(0.5)
        mid = eng.state()
        assert mid["supervised"] is True and mid["teaching"]["active"] == "" and not mid["replay"]["active"]
        assert mid["access_refused"] >= refused0 + 4
        assert _moved(before, mid) < 1e-3
        ws.send(json.dumps({"type": "stop"}))
        deadline = time.monotonic() + 10
        while not eng.state()["status"]["estop"] and time.monotonic() < deadline:
            time.sleep(0.1)
    assert eng.state()["status"]["estop"], "the viewer's STOP did not brake"


def test_page_without_token_gets_the_form_and_a_viewer_sees_only_stop(cell: Cell) -> None:
    """Headless Chromium: no token, the sign-in form alone; the printed URL signs in; a viewer's
    page has every control but STOP disabled."""
    sync_playwright = _playwright()
    import tempfile

    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = p.chromium.launch_persistent_context(profile, executable_path=str(CHROMIUM), args=FLAGS, headless=True)
        page = ctx.new_page()
        page.goto(cell.base + "/")
        assert page.locator("#signin").is_visible() and page.locator("#stop").count() == 0
        assert page.locator("#account").is_visible()  # a password file was given
        page.fill("#token", "not-the-token")
        page.click("#signin-button")
        assert "wrong token" in page.locator("#error").inner_text()
        page.fill("#user", "vera")
        page.fill("#password", PASSWORD)
        page.click("#signin-button")
        page.wait_for_function("() => window.pendant && window.pendant.role === 'viewer'", timeout=20_000)
        for sel in ("#teach-start", "#teach-stop", "#replay", "#sup-on", "#sup-off"):
            assert page.locator(sel).is_disabled(), sel
        assert page.locator("#stop").is_enabled()
        ctx.close()
        # the printed URL signs in (as the engineer) and lands on the page, the token gone from the address
        ctx = p.chromium.launch_persistent_context(profile, executable_path=str(CHROMIUM), args=FLAGS, headless=True)
        page = ctx.new_page()
        page.goto(cell.token_url)
        page.wait_for_function("() => window.pendant && window.pendant.role === 'engineer'", timeout=20_000)
        assert "token=" not in page.url
        assert page.locator("#sup-off").is_enabled() and page.locator("#teach-start").is_enabled()
        ctx.close()


def test_refusals_are_events_in_the_recording(cell: Cell) -> None:
    """Runs last: stops the system cleanly and reads its recording."""
    cell.pendant.stop()
    if cell.run.proc.poll() is None:
        cell.run.proc.send_signal(signal.SIGTERM)
        cell.run.wait(30)
    events = [m for t, m in read_standard(cell.rec) if t.endswith("/events/pendant")]
    refused = [e for e in events if e["kind"] == "access_refused"]
    assert len(refused) >= 10, [e["detail"] for e in events]
    assert any("not signed in" in e["detail"] or "without a session" in e["detail"] for e in refused)
    dropped = [m for t, m in read_standard(cell.rec) if t.endswith("/events/pendant") and m["kind"] == "invalid_input"]
    assert any("on another service's key" in e["detail"] for e in dropped), [e["detail"] for e in dropped]
