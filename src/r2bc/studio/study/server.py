"""``r2bc study run``: the experimenter's page and each participant's page, from one process.

    /?token=...            the experimenter's page: participants, where each is, the next condition, their links;
                           enrol the next participant, record a withdrawal
    /p/<id>?key=...        a participant's page: the walk (r2bc.studio.study.walk) — consent, practice, each
                           condition in the studio with a timer over it, its TLX, a break, ..., SUS, a comment,
                           thanks — and "stop taking part" on every step

A teaching step is the studio itself (``r2bc teach``'s serve, a person demonstrating at the page), on a port of
its own, in a frame of the participant's page; it stops itself after the plan's person-minutes. Everything is
the study folder's state: kill the server at any point, start it again with the same command, and every
participant's page (which keeps asking) carries on at the step they were at, a condition's studio resuming from
its session folder.

Security, as the studio's (r2bc.web.server): loopback unless told otherwise; the experimenter's link carries the
study folder's token, a participant's link their own key, each exchanged for a SameSite=Strict cookie (the
participant's scoped to their path, so two participants' pages in one browser do not mix); answers are JSON
posts, which another site's page cannot send with the cookie.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
from dataclasses import dataclass
from importlib import resources
from typing import Optional

from fastapi import FastAPI, Request
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

from r2bc.demonstrators import DemonstratorSpec
from r2bc.options import ServerOptions
from r2bc.session import Session, SessionConfig
from r2bc.studio.study.folder import StudyFolder
from r2bc.studio.study.instruments import SUS, TLX
from r2bc.studio.study.plan import StudyPlan
from r2bc.studio.study.walk import PRACTICE, Step, Walk, enroll
from r2bc.studio.timing import LATE_TICK_MS, StudioOptions
from r2bc.web.launch import host_names_this_machine, origin
from r2bc.web.server import FORBIDDEN, folder_token

log = logging.getLogger("r2bc.study")
COOKIE, PARTICIPANT_COOKIE = "r2bc_study", "r2bc_participant"
PAGES = {"experimenter": "experimenter.html", "participant": "participant.html"}
STATIC = {"study.js": "text/javascript", "study.css": "text/css"}


def _static(name: str) -> str:
    return resources.files("r2bc.studio.study").joinpath("static", name).read_text()


@dataclass
class Teaching:
    """A participant's studio, running: the step it teaches, its task and (once it listens) its server."""

    step: Step
    task: Optional[asyncio.Task] = None
    server: Optional[object] = None


class StudyServer:
    def __init__(self, study: StudyFolder, plan: StudyPlan, options: ServerOptions, speed: float = 1.0,
                 countdown: float = StudioOptions.countdown):
        self.study, self.plan, self.options, self.speed, self.countdown = study, plan, options, speed, countdown
        self.token = folder_token(study.folder)
        self.teaching: dict[str, Teaching] = {}
        self.finishing: set[asyncio.Task] = set()
        """Studios of earlier steps still finishing (practice's last refit): held until they end."""
        self.app = self._build_app()
        import uvicorn

        config = uvicorn.Config(self.app, host=options.host, port=options.port, log_level="warning", lifespan="off")
        self.server = uvicorn.Server(config)
        self.server.install_signal_handlers = lambda: None  # Ctrl-C and SIGTERM are the command's (r2bc.processes)

    # ---- serving ----------------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.server.servers[0].sockets[0].getsockname()[1] if self.server.started else self.options.port

    @property
    def origin(self) -> str:
        return origin(self.options.host, self.port)

    async def run(self, on_ready=None) -> None:
        task = asyncio.create_task(self.server.serve())
        try:
            while not self.server.started:
                if task.done():
                    task.result()
                    raise RuntimeError("the study's server stopped while starting")
                await asyncio.sleep(0.02)
            if on_ready is not None:
                on_ready(self)
            await asyncio.shield(task)  # Ctrl-C cancels this wait, not the server: it is told to exit below
        finally:
            tasks = [t.task for t in self.teaching.values()] + list(self.finishing)
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)  # each studio saves and closes its server
            self.server.should_exit = True
            await asyncio.wait({task}, timeout=5)

    # ---- participants' studios --------------------------------------------------------------------------
    def teaching_of(self, pid: str, step: Step) -> Teaching:
        """The participant's studio for ``step``, started if it is not running (a studio left from an earlier
        step, e.g. practice finishing its refit, runs on to its end)."""
        current = self.teaching.get(pid)
        if current is not None and current.step == step and not current.task.done():
            return current
        if current is not None and not current.task.done():
            self.finishing.add(current.task)
            current.task.add_done_callback(self.finishing.discard)
        teaching = Teaching(step)
        teaching.task = asyncio.create_task(self._teach(pid, step, teaching))
        teaching.task.add_done_callback(lambda task: self._ended(pid, step, task))
        self.teaching[pid] = teaching
        return teaching

    def _teaching_now(self, pid: str, walk: Walk) -> bool:
        """The participant is at a teaching step and its studio runs (not one started ahead of the step)."""
        current = self.teaching.get(pid)
        return current is not None and not current.task.done() and current.step == walk.current()

    @staticmethod
    def _ended(pid: str, step: Step, task: asyncio.Task) -> None:
        if not task.cancelled() and task.exception() is not None:  # the page asks again, and a new one starts
            log.error("%s's studio for %s failed: %r", pid, step.condition, task.exception())

    async def _teach(self, pid: str, step: Step, teaching: Teaching) -> None:
        from r2bc.studio.commands import serve

        record = self.study.participant(pid)
        task = Walk(self.study, self.plan, pid).task
        seed = record["index"] + (10_000 if step.kind == PRACTICE else 0)  # every condition: the same initial states
        session = Session(self.study.session_folder(pid, step.condition),
                          SessionConfig(task=task.name, mode=step.mode, seed=seed, demonstrator=DemonstratorSpec("person"),
                                        turns=Walk(self.study, self.plan, pid).turns_of(step.condition)))
        await serve(session, StudioOptions(countdown=self.countdown, speed=self.speed, stop_after=step.episodes,
                                           views=("teach",), joint_gamepads=self.plan.joint_gamepads),
                    ServerOptions(host=self.options.host, port=0),
                    on_ready=lambda server: setattr(teaching, "server", server))

    def stop_teaching(self, pid: str) -> None:
        teaching = self.teaching.pop(pid, None)
        if teaching is not None:
            teaching.task.cancel()

    # ---- what the pages are sent ------------------------------------------------------------------------
    def participant_state(self, pid: str) -> dict:
        walk = Walk(self.study, self.plan, pid)
        progress = walk.progress()
        step = Step(**progress["step"])
        state = {"participant": pid, "title": self.plan.title, **progress,
                 "conditions": len(walk.record["order"])}
        if step.kind == "consent":
            state["consent"] = self.plan.consent
        elif step.kind == "tlx":
            state["items"] = [dict(zip(("key", "name", "question", "low", "high"), item)) for item in TLX]
        elif step.kind == "sus":
            state["items"] = list(SUS)
        elif step.kind == "break":
            state["break_seconds"] = self.plan.break_seconds
        elif step.kind in (PRACTICE, "teach"):
            teaching = self.teaching_of(pid, step)
            server = teaching.server
            studio = server.pages if server is not None else None
            made = Session.progress_of(self.study.session_folder(pid, step.condition))
            demos = made["demos"] if made else 0
            running = studio.episode.t * walk.task.dt if studio is not None and studio.episode is not None else 0.0
            state["teaching"] = {
                "port": server.port if server is not None else None,
                "token": server.token if server is not None else None,
                "demos": demos, "episodes": step.episodes,
                "seconds_left": round(max(0.0, (step.episodes - demos) * walk.task.episode_seconds - running), 1),
                "finishing": demos >= step.episodes}
        upcoming = walk.next_teaching()
        if upcoming is not None:  # started while they read and answer: the studio is ready when they arrive
            self.teaching_of(pid, upcoming)
        return state

    def late_ticks(self, pid: str, order: list[str]) -> list[dict]:
        """The participant's conditions whose ticks ran later than LATE_TICK_MS (a loaded machine: the person
        saw the robots stutter, and the condition is marked in the report)."""
        late = []
        for condition in [PRACTICE, *order]:
            made = Session.progress_of(self.study.session_folder(pid, condition))
            worst = made and made.get("tick_late_max_ms")
            if worst is not None and worst > LATE_TICK_MS:
                late.append({"condition": condition, "tick_late_max_ms": worst})
        return late

    def experimenter_state(self) -> dict:
        rows = []
        for record in self.study.participants():
            walk = Walk(self.study, self.plan, record["id"])
            rows.append({"id": record["id"], "status": record["status"], "simulated": record.get("simulated", False),
                         "late_ticks": self.late_ticks(record["id"], record["order"]),
                         "order": record["order"], **walk.progress(),
                         "link": f"/p/{record['id']}?key={record['key']}" if record.get("key") else None,
                         "teaching": self._teaching_now(record["id"], walk)})
        return {"title": self.plan.title, "task": self.plan.task, "folder": str(self.study.folder),
                "late_tick_ms": LATE_TICK_MS,
                "conditions": [c.name for c in self.plan.conditions], "minutes": self.plan.minutes_per_condition,
                "participants": rows}

    # ---- the app ----------------------------------------------------------------------------------------
    def _build_app(self) -> FastAPI:
        app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)

        def host_ok(request: Request) -> bool:
            return host_names_this_machine(request.headers.get("host"), self.options.host, self.port)

        def experimenter(request: Request) -> bool:
            given = request.cookies.get(COOKIE)
            return host_ok(request) and bool(given) and secrets.compare_digest(given, self.token)

        def participant(request: Request, pid: str) -> Optional[dict]:
            record = self.study.participant(pid) if pid.isalnum() else {}
            given = request.cookies.get(PARTICIPANT_COOKIE)
            ok = host_ok(request) and record.get("key") and given and secrets.compare_digest(given, record["key"])
            return record if ok else None

        def page(name: str) -> HTMLResponse:
            return HTMLResponse(_static(PAGES[name]), headers={"Cache-Control": "no-store"})

        def refused(message: str, status: int = 400) -> JSONResponse:
            return JSONResponse({"error": message}, status_code=status)

        async def body(request: Request) -> dict:
            if request.headers.get("content-type", "").split(";")[0] != "application/json":
                raise ValueError("answers are sent as JSON")
            data = await request.json()
            if not isinstance(data, dict):
                raise ValueError("the answer must be an object")
            return data

        @app.get("/")
        async def index(request: Request):
            given = request.query_params.get("token")
            if given is not None and host_ok(request) and secrets.compare_digest(given, self.token):
                response = RedirectResponse("/", status_code=303)
                response.set_cookie(COOKIE, self.token, httponly=True, samesite="strict")
                return response
            return page("experimenter") if experimenter(request) else HTMLResponse(FORBIDDEN, status_code=403)

        @app.get("/static/{name}")
        async def static(name: str, request: Request):
            if name not in STATIC or not host_ok(request):
                return Response(status_code=404)
            return Response(_static(name), media_type=STATIC[name], headers={"Cache-Control": "no-store"})

        @app.get("/favicon.ico")
        async def favicon():
            return Response(status_code=204)

        @app.get("/api/study")
        async def study_state(request: Request):
            return JSONResponse(self.experimenter_state()) if experimenter(request) else refused("not allowed", 403)

        @app.post("/api/participants")
        async def add_participant(request: Request):
            if not experimenter(request):
                return refused("not allowed", 403)
            record = enroll(self.study, self.plan)
            log.info("enrolled %s (order %s)", record["id"], ", ".join(record["order"]))
            return JSONResponse({"id": record["id"], "link": f"/p/{record['id']}?key={record['key']}"})

        async def withdrawal(request: Request, pid: str, by: str) -> JSONResponse:
            """Record a withdrawal (by the participant or the experimenter) and stop their studio."""
            try:
                data = await body(request)
            except ValueError as exc:
                return refused(str(exc))
            Walk(self.study, self.plan, pid).withdraw(by, str(data.get("reason", "")))
            self.stop_teaching(pid)
            log.info("%s withdrawn by the %s", pid, by)
            return JSONResponse(self.participant_state(pid))

        @app.post("/api/participants/{pid}/withdraw")
        async def withdraw_participant(pid: str, request: Request):
            if not experimenter(request) or not self.study.participant(pid):
                return refused("not allowed", 403)
            return await withdrawal(request, pid, "experimenter")

        @app.get("/p/{pid}")
        async def participant_page(pid: str, request: Request):
            record = self.study.participant(pid) if pid.isalnum() else {}
            key = request.query_params.get("key")
            if key is not None and host_ok(request) and record.get("key") and secrets.compare_digest(key, record["key"]):
                response = RedirectResponse(f"/p/{pid}", status_code=303)  # drop the key from the address bar
                response.set_cookie(PARTICIPANT_COOKIE, key, httponly=True, samesite="strict", path=f"/p/{pid}")
                return response
            return page("participant") if participant(request, pid) else HTMLResponse(FORBIDDEN, status_code=403)

        not_theirs = "this page's link is not valid here"

        @app.get("/p/{pid}/api/step")
        async def step(pid: str, request: Request):
            if participant(request, pid) is None:
                return refused(not_theirs, 403)
            return JSONResponse(self.participant_state(pid))

        @app.post("/p/{pid}/api/answer")
        async def answer(pid: str, request: Request):
            if participant(request, pid) is None:
                return refused(not_theirs, 403)
            try:
                data = await body(request)
                Walk(self.study, self.plan, pid).answer(str(data.get("kind")), data.get("value"))
            except ValueError as exc:
                return refused(str(exc))
            return JSONResponse(self.participant_state(pid))

        @app.post("/p/{pid}/api/withdraw")
        async def withdraw(pid: str, request: Request):
            if participant(request, pid) is None:
                return refused(not_theirs, 403)
            return await withdrawal(request, pid, "participant")

        return app
