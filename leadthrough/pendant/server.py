"""The pendant's web server (Starlette on uvicorn) and ``leadthrough pendant DEPLOY``.

Routes: ``/`` the page, ``/static/*`` its script and style, ``/api/state`` the newest state as
JSON (for scripts), ``/api/config`` what the page draws the workspace from, ``/ws`` the live
websocket: the server pushes the state every :data:`PUSH_PERIOD` and takes the page's requests
(:mod:`leadthrough.pendant.controls`: validated, bounded, rate-limited per connection).

Hardening: it listens on 127.0.0.1 unless told otherwise; the Host header must name this
server (no DNS rebinding) and a websocket's Origin must be the page's own (no other site's
page can drive it); at most :data:`MAX_CLIENTS` websockets; uvicorn refuses websocket frames
over 4 KiB. uvicorn runs in a second thread, the bus (:class:`~leadthrough.pendant.bus.PendantBus`)
in the main thread, where SIGINT/SIGTERM stop both.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import threading
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request as HttpRequest
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from leadthrough.pendant.bus import PendantBus
from leadthrough.pendant.controls import MAX_REFUSED, HandReq, RateLimit, ReleaseReq, ReplayReq, parse

STATIC = Path(__file__).resolve().parent / "static"
PUSH_PERIOD = 0.02  # s between two state pushes to a page (50 Hz)
MAX_CLIENTS = 8


def build_app(bus: PendantBus, allowed_hosts: list[str]) -> Starlette:
    """The ASGI app serving ``bus``'s state; ``allowed_hosts``: Host header names accepted."""

    async def index(request: HttpRequest) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def api_state(request: HttpRequest) -> Response:
        return JSONResponse(bus.snapshot, headers={"Cache-Control": "no-store"})

    async def api_config(request: HttpRequest) -> Response:
        return JSONResponse(bus.config)

    async def ws_endpoint(ws: WebSocket) -> None:
        origin = ws.headers.get("origin")
        host = ws.headers.get("host", "")
        if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
            await ws.close(code=1008)  # another site's page: policy violation
            return
        if bus.clients >= MAX_CLIENTS:
            await ws.close(code=1013)  # try again later
            return
        await ws.accept()
        bus.clients += 1
        limit = RateLimit()
        refused = 0
        engaged = False
        replaying = False

        async def push() -> None:
            last: dict[str, Any] | None = None
            await ws.send_json({"config": bus.config})
            while True:
                snap = bus.snapshot
                if snap is not last:
                    await ws.send_json({"state": snap})
                    last = snap
                await asyncio.sleep(PUSH_PERIOD)

        sender = asyncio.create_task(push())
        try:
            while True:
                text = await ws.receive_text()
                req = parse(text) if limit.allow() else None
                if req is None:
                    refused += 1
                    if refused >= MAX_REFUSED:
                        await ws.close(code=1008)
                        break
                    continue
                if isinstance(req, HandReq):
                    engaged = engaged or req.engaged
                if isinstance(req, ReplayReq):
                    replaying = True
                bus.submit(req)
        except WebSocketDisconnect as exc:
            print(f"[pendant] a page disconnected (code {exc.code})", file=sys.stderr, flush=True)
        except RuntimeError as exc:
            print(f"[pendant] a page's websocket failed: {exc}", file=sys.stderr, flush=True)
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
            bus.clients -= 1
            if engaged:  # the page went away with the hand: let go at once
                bus.submit(HandReq(type="hand", x=0.0, y=0.0, engaged=False))
            if replaying:
                bus.submit(ReleaseReq(type="release"))

    async def favicon(request: HttpRequest) -> Response:
        return Response(status_code=204)

    routes = [
        Route("/", index),
        Route("/favicon.ico", favicon),
        Route("/api/state", api_state),
        Route("/api/config", api_config),
        WebSocketRoute("/ws", ws_endpoint),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    return Starlette(routes=routes, middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)])


def serve(deploy_path: str, host: str | None, bind: str, port: int, work: Path) -> int:
    """Run the pendant until SIGINT/SIGTERM; returns the exit code."""
    import uvicorn

    from services.common.deploy import load_deploy

    deploy = load_deploy(deploy_path)
    d = deploy.deploy
    if host is None:
        host = next((h for h, hc in d.hosts.items() if "recorder" in hc.services), next(iter(d.hosts)))
    elif host not in d.hosts:
        print(f"pendant: {deploy_path}: no host {host!r}; hosts are {', '.join(d.hosts)}", file=sys.stderr)
        return 2
    bus = PendantBus(deploy, host, work)
    allowed = ["localhost", "127.0.0.1", "[::1]", bind]
    app = build_app(bus, allowed)
    config = uvicorn.Config(app, host=bind, port=port, log_level="warning", ws_max_size=4096, lifespan="off")
    server = uvicorn.Server(config)
    web = threading.Thread(target=server.run, name="pendant-web", daemon=True)
    web.start()
    if bind not in ("127.0.0.1", "localhost", "::1"):
        print(
            f"WARNING [pendant] listening on {bind}: anyone who reaches port {port} sees the robot and can stop it "
            "(and, in simulation, guide it)",
            file=sys.stderr,
            flush=True,
        )
    print(
        f"[pendant] http://{'127.0.0.1' if bind == '0.0.0.0' else bind}:{port}/ (host {host})",
        file=sys.stderr,
        flush=True,
    )
    try:
        bus.run()
    finally:
        server.should_exit = True
        web.join(timeout=5.0)
    return 0
