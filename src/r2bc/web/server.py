"""The page's web server: the page and one websocket, from one process, thin over its host (r2bc.web.pages:
the teaching studio or a deployment).

Security of a server on localhost (any page the person visits can try ws://127.0.0.1:PORT, and DNS rebinding
defeats a check of the Host header alone):
- binds 127.0.0.1 unless told otherwise (``--host 0.0.0.0`` prints a loud warning);
- a random token in the printed URL is exchanged for an HttpOnly, SameSite=Strict cookie, and the URL is
  redirected to drop it; every request and the websocket upgrade need the token. A session keeps its token
  (``folder_token``: a file readable by its owner only), so a page left open across a restart reconnects;
  ``/alive`` tells a page whose socket closed whether the server is down (retry) or refuses its token (stop);
- the upgrade checks that Origin is this server's own origin and that Host names this server;
- every message is validated (r2bc.web.protocol): a bad one is refused with its reason and logged, and
  the server goes on.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import os
import secrets
from importlib import resources
from pathlib import Path
from typing import Optional

from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from r2bc.web.launch import host_names_this_machine, origin
from r2bc.web.pages import DEFAULT_PORT, Pages
from r2bc.web.protocol import MAX_MESSAGE_BYTES, BadMessage, parse

log = logging.getLogger("r2bc.web")
COOKIE = "r2bc_studio"
STATIC = {"studio.js": "text/javascript", "studio.css": "text/css"}
FORBIDDEN = """<!doctype html><meta charset="utf-8"><title>r2bc studio</title>
<body style="font-family:sans-serif;max-width:40em;margin:4em auto">
<h1>Open the link that <code>r2bc teach</code> printed</h1>
<p>The studio only answers the page opened from the link printed in the terminal: it carries a secret token,
so that other web pages cannot drive your robots.</p></body>"""


TOKEN_FILE = ".page-token"


def folder_token(folder: Path) -> str:
    """The page's token of a session (or an export folder): made once, kept in ``folder`` with mode 0600, so a
    rerun of the command serves the same link and an open page carries on."""
    path = Path(folder) / TOKEN_FILE
    if path.exists():
        token = path.read_text().strip()
        if token:
            return token
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    fd = os.open(path.with_name(path.name + ".tmp"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(path.with_name(path.name + ".tmp"), path)
    return token


def _static(name: str) -> str:
    return resources.files("r2bc.web").joinpath("static", name).read_text()


class Channel:
    """What one page is sent. States are latest-wins: a slow page gets the newest state, not a backlog."""

    def __init__(self, websocket: WebSocket):
        self.websocket = websocket
        self.pending: list[dict] = []
        self.ready = asyncio.Event()
        self.task = asyncio.create_task(self._send_loop())

    async def put(self, msg: dict) -> None:
        if msg.get("type") == "state":
            self.pending = [m for m in self.pending if m.get("type") != "state"]
        self.pending.append(msg)
        self.ready.set()

    async def _send_loop(self) -> None:
        try:
            while True:
                await self.ready.wait()
                self.ready.clear()
                batch, self.pending = self.pending, []
                for msg in batch:
                    await self.websocket.send_text(json.dumps(msg))
        except Exception:  # the page went away: its receive loop ends the connection
            return


def build_app(pages: Pages, token: str, port_of, bind_host: str) -> FastAPI:
    """The page (/), its script and style (/static/...) and the websocket (/ws). ``port_of()`` gives the
    port the server listens on (known once it started)."""
    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
    ids = itertools.count()
    n_agents, action_dim = pages.task.n_agents, pages.task.action_dim

    def host_ok(host: Optional[str]) -> bool:
        return host_names_this_machine(host, bind_host, port_of())

    def authorised(value: Optional[str]) -> bool:
        return bool(value) and secrets.compare_digest(value, token)

    @app.get("/")
    async def index(request: Request):
        if not host_ok(request.headers.get("host")):
            return HTMLResponse(FORBIDDEN, status_code=403)
        given = request.query_params.get("token")
        if given is not None:
            if not authorised(given):
                return HTMLResponse(FORBIDDEN, status_code=403)
            response = RedirectResponse("/", status_code=303)  # drop the token from the address bar
            response.set_cookie(COOKIE, token, httponly=True, samesite="strict")
            return response
        if not authorised(request.cookies.get(COOKIE)):
            return HTMLResponse(FORBIDDEN, status_code=403)
        return HTMLResponse(_static("index.html"), headers={"Cache-Control": "no-store"})

    @app.get("/alive")
    async def alive(request: Request):
        """204 while this server accepts the page's cookie; 403 when it does not (another session's link)."""
        ok = host_ok(request.headers.get("host")) and authorised(request.cookies.get(COOKIE))
        return Response(status_code=204 if ok else 403)

    @app.get("/favicon.ico")
    async def favicon():
        return Response(status_code=204)

    @app.get("/static/{name}")
    async def static(name: str, request: Request):
        if name not in STATIC or not authorised(request.cookies.get(COOKIE)) or \
                not host_ok(request.headers.get("host")):
            return Response(status_code=404)
        return Response(_static(name), media_type=STATIC[name], headers={"Cache-Control": "no-store"})

    @app.websocket("/ws")
    async def ws(websocket: WebSocket):
        host, origin = websocket.headers.get("host"), websocket.headers.get("origin")
        if not host_ok(host) or origin != f"http://{host}":
            log.warning("refused a websocket from origin %r (host %r)", origin, host)
            await websocket.close(code=1008)
            return
        if not authorised(websocket.cookies.get(COOKIE) or websocket.query_params.get("token")):
            log.warning("refused a websocket without the session's token (origin %r)", origin)
            await websocket.close(code=1008)
            return
        await websocket.accept()
        client = next(ids)
        channel = Channel(websocket)
        await pages.connect(client, channel.put)
        try:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    break
                try:
                    if message.get("text") is None:
                        raise BadMessage("binary messages are not accepted")
                    msg, notes = parse(message["text"], n_agents, action_dim)
                except BadMessage as exc:
                    log.warning("refused a message: %s", exc)
                    await channel.put({"type": "error", "message": f"refused: {exc}"})
                    continue
                for note in notes:
                    log.info("input clamped: %s", note)
                try:
                    await pages.receive(client, msg)
                except Exception as exc:  # a fault in one message never takes the server down
                    log.exception("handling %s failed", msg.type)
                    await channel.put({"type": "error", "message": f"{msg.type} failed: {exc}"})
        except WebSocketDisconnect:
            pass
        finally:
            channel.task.cancel()
            await pages.disconnect(client)

    return app


class PageServer:
    """uvicorn serving ``build_app`` on (host, port); port 0 picks a free one."""

    def __init__(self, pages: Pages, host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: Optional[str] = None):
        import uvicorn

        self.pages, self.host = pages, host
        self.token = token or secrets.token_urlsafe(24)
        self._port = port
        self.app = build_app(pages, self.token, lambda: self.port, host)
        config = uvicorn.Config(self.app, host=host, port=port, log_level="warning", lifespan="off",
                                ws_max_size=max(MAX_MESSAGE_BYTES * 16, 65536), ws_ping_interval=None)
        self.server = uvicorn.Server(config)
        # Ctrl-C and SIGTERM are the command's (r2bc.processes.signals_interrupt), not each server's: uvicorn would
        # swap in its own handler while it serves and put back the one it found when it stops, so two servers that
        # stop out of order (a study's participants) leave a stopped server's handler in place and SIGTERM unheard
        self.server.capture_signals = contextlib.nullcontext
        self._task: Optional[asyncio.Task] = None

    @property
    def port(self) -> int:
        if self.server.started and self.server.servers:
            return self.server.servers[0].sockets[0].getsockname()[1]
        return self._port

    async def start(self) -> None:
        self._task = asyncio.create_task(self.server.serve())
        while not self.server.started:
            if self._task.done():
                self._task.result()  # raises the reason (e.g. the port is taken)
                raise RuntimeError("the page's server stopped while starting")
            await asyncio.sleep(0.02)

    @property
    def origin(self) -> str:
        return origin(self.host, self.port)

    @property
    def url(self) -> str:
        return f"{self.origin}/?token={self.token}"

    @property
    def ws_url(self) -> str:
        return self.origin.replace("http://", "ws://") + "/ws"

    async def stop(self) -> None:
        self.server.should_exit = True
        if self._task is not None:
            try:
                await asyncio.wait_for(self._task, timeout=5)
            except (asyncio.TimeoutError, asyncio.CancelledError):
                pass
