"""The pendant's web server (Starlette on uvicorn) and ``leadthrough pendant DEPLOY``.

Routes: ``/`` the page, ``/static/*`` its script and style, ``/api/state`` the newest state as
JSON (for scripts), ``/api/config`` what the page draws the workspace from, ``/ws`` the live
websocket: the server pushes the state every :data:`PUSH_PERIOD` and takes the page's requests
(:mod:`leadthrough.pendant.controls`: validated, bounded, rate-limited per connection).

Sign-in (:mod:`leadthrough.pendant.auth`): every route but the sign-in form needs a session
cookie, got for the start's token (the printed URL carries it) or a password file's account;
each request of a page is checked against its role, and each refusal is counted and reported
as an Event. Hardening beyond that: it listens on 127.0.0.1 unless told otherwise; the Host
header must name this server (no DNS rebinding) and a websocket's Origin must be the page's own
(no other site's page can drive it); the cookie is ``HttpOnly`` and ``SameSite=Strict``; at most
:data:`MAX_CLIENTS` websockets; uvicorn refuses websocket frames over 4 KiB. uvicorn runs in
a second thread, the bus (:class:`~leadthrough.pendant.bus.PendantBus`) in the main thread,
where SIGINT/SIGTERM stop both.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import HTTPConnection as HttpConnection
from starlette.requests import Request as HttpRequest
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from leadthrough.pendant.auth import COOKIE, ROLES, SESSION_MAX, Auth, Role, Session, load_users, refusal
from leadthrough.pendant.bus import PendantBus
from leadthrough.pendant.controls import MAX_REFUSED, HandReq, RateLimit, ReleaseReq, ReplayReq, StopReq, parse

STATIC = Path(__file__).resolve().parent / "static"
PUSH_PERIOD = 0.02  # s between two state pushes to a page (50 Hz)
MAX_CLIENTS = 8
MAX_FORM_BYTES = 4096  # longest sign-in form body accepted [bytes]
SESSION_CHECK = 1.0  # s between two checks that a connected page's session still holds
SIGN_IN = (STATIC / "signin.html").read_text(encoding="utf-8")
Handler = Callable[[HttpRequest], Awaitable[Response]]


def _client(conn: HttpConnection) -> str:
    """The peer address of a request (what sign-in failures are counted by)."""
    return conn.client.host if conn.client is not None else "?"


def _with_session(sid: str) -> Response:
    """A redirect to the page that sets the session cookie ``sid``."""
    r = RedirectResponse("/", status_code=303)
    r.set_cookie(COOKIE, sid, httponly=True, samesite="strict", path="/", max_age=int(SESSION_MAX))
    return r


async def _favicon(request: HttpRequest) -> Response:
    return Response(status_code=204)


@dataclass
class _Held:
    """What a page's websocket holds, to be let go when it closes: the hand, a replay."""

    engaged: bool = False
    replaying: bool = False


class _Site:
    """The route handlers over one bus and one sign-in (:func:`build_app` wires them)."""

    def __init__(self, bus: PendantBus, auth: Auth) -> None:
        self.bus = bus
        self.auth = auth
        self.static = StaticFiles(directory=STATIC)

    # ------------------------------------------------------------------ sign-in
    def signed_in(self, conn: HttpConnection) -> Session | None:
        return self.auth.session(conn.cookies.get(COOKIE))

    def refuse(self, conn: HttpConnection, why: str) -> None:
        """Count a refusal and report it (an Event of the bus)."""
        self.auth.refused += 1
        self.bus.access_refused(f"{_client(conn)} {conn.url.path}: {why}")

    def sign_in_form(self, error: str = "", status: int = 200) -> Response:
        html = SIGN_IN.replace("{error}", escape(error)).replace("{users}", "" if self.auth.users else "hidden")
        return HTMLResponse(html, status_code=status, headers={"Cache-Control": "no-store"})

    def attempt(self, conn: HttpConnection, **creds: str) -> Response:
        """Sign in with ``creds``: the page with a session cookie, or the form with why not."""
        sid, why = self.auth.sign_in(_client(conn), **creds)
        if sid is None:
            self.bus.access_refused(f"{_client(conn)}: sign-in refused: {why}")
            return self.sign_in_form(why, 401)
        s = self.auth.sessions[sid]
        self.bus.note(f"{_client(conn)} signed in as {s.user} ({s.role})")
        return _with_session(sid)

    async def index(self, request: HttpRequest) -> Response:
        token = request.query_params.get("token")
        if token is not None:  # the printed URL: exchange the token for a session, drop it from the address
            return self.attempt(request, token=token[:256])
        if self.signed_in(request) is None:
            return self.sign_in_form()
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def login(self, request: HttpRequest) -> Response:
        body = b""
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_FORM_BYTES:
                return self.sign_in_form("sign-in form too long", 413)
        form = {k: v[0] for k, v in parse_qs(body.decode("utf-8", "replace"), max_num_fields=8).items()}
        token, user, password = form.get("token", ""), form.get("user", ""), form.get("password", "")
        if not (token or user or password):
            return self.sign_in_form("give the token, or a user and password", 401)
        return self.attempt(request, token=token[:256], user=user[:64], password=password[:1024])

    async def logout(self, request: HttpRequest) -> Response:
        self.auth.sign_out(request.cookies.get(COOKIE))
        r = RedirectResponse("/", status_code=303)
        r.delete_cookie(COOKIE, path="/")
        return r

    def guarded(self, handler: Handler) -> Handler:
        """``handler``, for signed-in pages only (401 and a counted refusal otherwise)."""

        async def inner(request: HttpRequest) -> Response:
            if self.signed_in(request) is None:
                self.refuse(request, "not signed in")
                return JSONResponse({"error": "not signed in"}, status_code=401)
            return await handler(request)

        return inner

    # ------------------------------------------------------------------ what a page reads
    async def api_state(self, request: HttpRequest) -> Response:
        return JSONResponse(self.bus.snapshot, headers={"Cache-Control": "no-store"})

    async def api_config(self, request: HttpRequest) -> Response:
        return JSONResponse(self.bus.config)

    async def static_file(self, request: HttpRequest) -> Response:
        return await self.static.get_response(request.path_params["path"], request.scope)

    # ------------------------------------------------------------------ the websocket
    async def ws_endpoint(self, ws: WebSocket) -> None:
        """A page's live connection: state pushed, requests taken, what it held let go at the end."""
        sid = ws.cookies.get(COOKIE)
        session = await self._admit(ws, sid)
        if session is None:
            return
        await ws.accept()
        self.bus.clients += 1
        held = _Held()
        sender = asyncio.create_task(self._push(ws, sid, session))
        try:
            await self._take_requests(ws, session, held)
        except WebSocketDisconnect as exc:
            print(f"[pendant] a page disconnected (code {exc.code})", file=sys.stderr, flush=True)
        except RuntimeError as exc:
            print(f"[pendant] a page's websocket failed: {exc}", file=sys.stderr, flush=True)
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
            self.bus.clients -= 1
            self._let_go(held)

    async def _admit(self, ws: WebSocket, sid: str | None) -> Session | None:
        """The session of a websocket that may connect; None once one that may not is closed."""
        origin = ws.headers.get("origin")
        host = ws.headers.get("host", "")
        if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
            self.refuse(ws, f"websocket from another origin {origin[:100]!r}")
            await ws.close(code=1008)  # another site's page: policy violation
            return None
        session = self.auth.session(sid)
        if session is None:
            self.refuse(ws, "websocket without a session")
            await ws.close(code=1008)
            return None
        if self.bus.clients >= MAX_CLIENTS:
            await ws.close(code=1013)  # try again later
            return None
        return session

    async def _push(self, ws: WebSocket, sid: str | None, session: Session) -> None:
        """Send the configuration, then each new state every :data:`PUSH_PERIOD`; close the
        socket once the session has ended (checked every :data:`SESSION_CHECK`)."""
        last: dict[str, Any] | None = None
        await ws.send_json({"config": self.bus.config, "role": session.role, "user": session.user})
        checked = time.monotonic()
        while True:
            snap = self.bus.snapshot
            if snap is not last:
                await ws.send_json({"state": snap})
                last = snap
            await asyncio.sleep(PUSH_PERIOD)
            if time.monotonic() - checked >= SESSION_CHECK:  # a connected page keeps its session alive
                checked = time.monotonic()
                if self.auth.session(sid) is None:  # signed out, or past its time: the page signs in again
                    self.bus.note(f"{session.user}: session ended, its page disconnected")
                    await ws.close(code=1008)
                    return

    async def _take_requests(self, ws: WebSocket, session: Session, held: _Held) -> None:
        """Hand the page's requests to the bus: a stop always; others valid, within the rate and
        the role (:data:`MAX_REFUSED` invalid or over-rate ones close the socket)."""
        limit = RateLimit()
        refused = 0
        while True:
            req = parse(await ws.receive_text())
            if isinstance(req, StopReq):  # never refused to a signed-in page, not even over the rate
                self.bus.submit(req)
                continue
            if req is None or not limit.allow():
                refused += 1
                if refused >= MAX_REFUSED:
                    await ws.close(code=1008)
                    return
                continue
            why = refusal(session.role, req) or self.bus.plant_refusal(req)
            if why is not None:
                self.refuse(ws, f"{session.user}: {why}")
                await ws.send_json({"refused": why})
                continue
            if isinstance(req, HandReq):
                held.engaged = held.engaged or req.engaged
            if isinstance(req, ReplayReq):
                held.replaying = True
            self.bus.submit(req)

    def _let_go(self, held: _Held) -> None:
        """A page went away: release the hand it held at once, and its replay."""
        if held.engaged:
            self.bus.submit(HandReq(type="hand", x=0.0, y=0.0, engaged=False))
        if held.replaying:
            self.bus.submit(ReleaseReq(type="release"))


def build_app(bus: PendantBus, allowed_hosts: list[str], auth: Auth) -> Starlette:
    """The ASGI app serving ``bus``'s state to pages signed in with ``auth``; ``allowed_hosts``:
    Host header names accepted."""
    site = _Site(bus, auth)
    routes = [
        Route("/", site.index),
        Route("/login", site.login, methods=["POST"]),
        Route("/logout", site.logout, methods=["POST"]),
        Route("/favicon.ico", _favicon),
        Route("/api/state", site.guarded(site.api_state)),
        Route("/api/config", site.guarded(site.api_config)),
        WebSocketRoute("/ws", site.ws_endpoint),
        Route("/static/{path:path}", site.guarded(site.static_file)),
    ]
    return Starlette(routes=routes, middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)])


def serve(
    deploy_path: str,
    host: str | None,
    bind: str,
    port: int,
    work: Path,
    *,
    taught: Path,
    token_role: Role = "engineer",
    users_file: Path | None = None,
    token: bool = True,
) -> int:
    """Run the pendant until SIGINT/SIGTERM; returns the exit code.

    ``taught``: the recorder's folder of taught paths (only files inside it are replayed);
    ``token``: make a sign-in token and print the URL carrying it, giving ``token_role``;
    ``users_file``: a password file (:func:`leadthrough.pendant.auth.load_users`)."""
    import uvicorn

    from services.common.deploy import load_deploy

    deploy = load_deploy(deploy_path)
    d = deploy.deploy
    if host is None:
        host = next((h for h, hc in d.hosts.items() if "recorder" in hc.services), next(iter(d.hosts)))
    elif host not in d.hosts:
        print(f"pendant: {deploy_path}: no host {host!r}; hosts are {', '.join(d.hosts)}", file=sys.stderr)
        return 2
    if token_role not in ROLES:
        print(f"pendant: --token-role {token_role!r}: one of {', '.join(ROLES)}", file=sys.stderr)
        return 2
    try:
        users = load_users(users_file) if users_file is not None else {}
        auth = Auth(Auth.new_token() if token else None, token_role, users)
    except (OSError, ValueError) as exc:
        print(f"pendant: {exc}", file=sys.stderr)
        return 2
    bus = PendantBus(deploy, host, work, taught)
    allowed = ["localhost", "127.0.0.1", "[::1]", bind]
    app = build_app(bus, allowed, auth)
    config = uvicorn.Config(app, host=bind, port=port, log_level="warning", ws_max_size=4096, lifespan="off")
    server = uvicorn.Server(config)
    web = threading.Thread(target=server.run, name="pendant-web", daemon=True)
    web.start()
    if bind not in ("127.0.0.1", "localhost", "::1"):
        print(
            f"WARNING [pendant] listening on {bind}: whoever reaches port {port} sees the sign-in form; "
            "the token and the passwords cross the network in clear (plain HTTP)",
            file=sys.stderr,
            flush=True,
        )
    url = f"http://{'127.0.0.1' if bind == '0.0.0.0' else bind}:{port}/"
    print(f"[pendant] {url} (host {host})", file=sys.stderr, flush=True)
    if auth.token is not None:
        print(f"[pendant] sign in as {token_role}: {url}?token={auth.token}", file=sys.stderr, flush=True)
    if users:
        print(f"[pendant] {len(users)} account(s) from {users_file}", file=sys.stderr, flush=True)
    try:
        bus.run()
    finally:
        server.should_exit = True
        web.join(timeout=5.0)
    return 0
