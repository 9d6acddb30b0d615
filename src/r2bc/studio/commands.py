"""``r2bc teach``: the teaching studio on a session folder, until its budget is in or Ctrl-C (or SIGTERM,
SIGHUP) stops it; a stop loses at most the episode in flight, and the same command resumes."""

from __future__ import annotations

import asyncio
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from r2bc.experts import load_expert
from r2bc.options import TASK_HELP, DemonstratorOptions, ScenarioOptions, ServerOptions, group, option
from r2bc.policies import HIDDEN
from r2bc.processes import run_as_live_loop, stop_reason
from r2bc.needs import SESSION_TURNS
from r2bc.session import ROUND_ROBIN, Session, SessionConfig, demonstrations
from r2bc.studio.studio import Studio
from r2bc.studio.timing import StudioOptions
from r2bc.takeovers import TakeoverBudget
from r2bc.tasks import get_task, task_slug

@dataclass(frozen=True)
class PersonOrSimulated(DemonstratorOptions):
    """who demonstrates (you, or a simulated person through the page's own messages)"""

    demonstrator: str = option("person", "person (default: you, at the page), or expert / heuristic: a simulated "
                                         "person that drives through the page's own messages")


def check_expert(task, expert: Optional[str], accept: bool) -> None:
    """Refuse (one line) an expert no better than random or standing still, from its card or measured."""
    from r2bc.evaluate import check_reference, reference, refuse_weak_expert, saturation_note, weakness
    from r2bc.experts import expert_card
    from r2bc.tasks import observation_size

    card = expert_card(task, Path(expert) if expert else None)
    if "eval_return" in card and "random_return" in card:
        expert_return, random_return, still = card["eval_return"], card["random_return"], card.get("still_return")
        refuse_weak_expert(task, weakness(expert_return, random_return, still), accept)
    else:
        ref = check_reference(reference(task, load_expert(task, expert, obs_dim=observation_size(task))), task, accept)
        expert_return, random_return, still = ref.expert_return, ref.random_return, ref.still_return
    note = saturation_note(task.name, expert_return, random_return, still)
    if note:
        print(note, file=sys.stderr)


@dataclass(frozen=True)
class TeachOptions:
    """the teaching studio: teach the team in the browser, one robot at a time"""

    task: str = option("navigation", TASK_HELP)
    scenario: ScenarioOptions = group(ScenarioOptions)
    session: Optional[str] = option(None, "session folder (default sessions/<task>-<mode>); rerun the same command "
                                          "to resume it")
    mode: str = option(ROUND_ROBIN, "round-robin (R2BC: one robot per episode, in turn) or joint (drive every "
                                    "robot: the demonstrations JBC and decentralized JBC train on)")
    seed: int = option(SessionConfig.seed, "training seed: the initial states of r2bc train's seed")
    k: int = option(SessionConfig.k, "refit every k rounds")
    hidden: tuple[int, ...] = option(HIDDEN, "MLP hidden sizes", many=True)
    server: ServerOptions = group(ServerOptions)
    speed: str = option("1", "simulated seconds per second: 1 real time, 0.5 slow motion; max: as fast as a "
                             "simulated demonstrator answers")
    countdown: Optional[float] = option(None, "seconds of 3-2-1 before each episode (default 3; 0 at --speed max)")
    budget: Optional[int] = option(None, "stop once the session holds this many demonstrations (refit and scored)")
    async_refits: bool = option(False, "do not wait for refits: continue on the current policies (not Algorithm 1)")
    interventions: int = option(TakeoverBudget.count, "watch and intervene: takeovers per episode")
    intervention_seconds: float = option(TakeoverBudget.seconds, "... each at most this long")
    keep_interventions: bool = option(False, "intervened steps join that robot's buffer (flagged as interventions)")
    import_deployment: tuple[str, ...] = option((), "r2bc deploy logs (DIR/deployments/deployment_NNNNN.parquet) whose "
                                          "takeovers become demonstrations of the robots taken over, then teach on",
                                      many=True, metavar="LOG")
    demonstrator: PersonOrSimulated = group(PersonOrSimulated)
    turns: str = option(SessionConfig.turns, "who is taught next: round-robin (Algorithm 1) or uncertainty (the "
                                             "robot whose bootstrap ensemble disagrees most on the latest "
                                             "demonstrations; the card shows every robot's need)",
                        choices=SESSION_TURNS)
    teachers: int = option(SessionConfig.teachers, "teacher seats: K people, each at a page of their own (open the "
                                                   "link K times), each driving their own robot in the same "
                                                   "episode; a round is ceil(N/K) episodes")

    def session_config(self, task: str) -> SessionConfig:
        d = self.demonstrator
        return SessionConfig(task=task, mode=self.mode, seed=self.seed, k=self.k, hidden=tuple(self.hidden),
                             expert=d.expert, demonstrator=d.spec(), interventions=self.interventions,
                             intervention_seconds=self.intervention_seconds,
                             keep_interventions=self.keep_interventions, teachers=self.teachers,
                             turns=self.turns)

    def studio_options(self) -> StudioOptions:
        speed = 0.0 if self.speed == "max" else float(self.speed)
        if speed < 0:
            raise ValueError(f"speed must be > 0 (or max), got {self.speed}")
        if speed == 0 and self.demonstrator.demonstrator == "person":
            raise ValueError("--speed max waits for each answer: it is for a simulated demonstrator "
                             "(--demonstrator expert); a person needs real time or slow motion (e.g. --speed 0.5)")
        countdown = self.countdown if self.countdown is not None else (0.0 if speed == 0 else StudioOptions.countdown)
        return StudioOptions(countdown=countdown, speed=speed, wait_for_refit=not self.async_refits,
                             stop_after=self.budget)


async def serve(session: Session, options: StudioOptions, server_options: ServerOptions = ServerOptions(),
                on_ready=None) -> Session:
    """Run the studio until it is done (``options.stop_after``) or cancelled (Ctrl-C); a simulated
    demonstrator (the session's, unless a person) drives it through the websocket."""
    try:  # the studio extra: FastAPI, uvicorn, websockets
        from r2bc.studio.simulated import drive
        from r2bc.web.launch import announce
        from r2bc.web.server import PageServer, folder_token
    except ImportError as exc:
        raise ValueError(f"the studio needs the studio extra ({exc.name} is missing): pip install -e '.[studio]'") \
            from None

    studio = Studio(session, options)
    server = PageServer(studio, host=server_options.host, port=server_options.port,
                        token=folder_token(session.folder))
    await server.start()
    drivers = []
    try:
        await studio.start()
        announce(server_options.host, f"r2bc studio: {session.task.name}, {session.config.mode}, session "
                 f"{session.folder}", server.url, "anyone on this network who has the link below can\ndrive the "
                 "session. Share the link only with the person teaching.", server_options.open)
        if on_ready is not None:
            on_ready(server)
        spec, K = session.config.demonstrator, session.config.teachers
        if spec.kind != "person":
            from r2bc.turns import seat_demonstrators

            expert = load_expert(session.task, session.config.expert, obs_dim=session.obs_dim)
            seats = seat_demonstrators(spec, session.task, expert, K)  # one: the spec's own demonstrator
            studio.demonstrator_name = seats[0].name if K == 1 else f"{K} teachers: " + ", ".join(d.name for d in seats)
            drivers = [asyncio.create_task(drive(server.ws_url, server.origin, server.token, d, session.task,
                                                 seat=j if K > 1 else None)) for j, d in enumerate(seats)]
        await studio.finished()
    finally:
        for driver in drivers:
            driver.cancel()
        await server.stop()
        await studio.close()
    return session


def run_teach(options: TeachOptions) -> None:
    task = options.scenario.resolve(options.task)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    folder = Path(options.session or f"sessions/{task_slug(get_task(task))}-{options.mode}")
    studio_options = options.studio_options()
    if not (folder / "session.json").exists():  # a session begins against an expert that beats random and still
        check_expert(get_task(task), options.demonstrator.expert, options.demonstrator.accept_weak_expert)
    session = Session(folder, options.session_config(task))
    if session.demos:
        print(f"resuming {folder}: {demonstrations(session.demos)}, policies v{session.version}")
    for log in options.import_deployment:
        entry = session.import_deployment(Path(log))
        print(f"imported {log}: {entry['takeovers']} takeovers, {sum(entry['kept_steps_per_robot'])} steps "
              f"(per robot {entry['kept_steps_per_robot']}) join the buffers from the next refit on")
    if session.config.demonstrator.kind == "person" and studio_options.speed > 0:
        run_as_live_loop()  # a person's ticks come first (a simulated one is waited for: it needs no deadline)
    try:
        asyncio.run(serve(session, studio_options, options.server))
    except KeyboardInterrupt as stop:  # Ctrl-C, or SIGTERM / SIGHUP (r2bc.cli)
        why = f" ({stop_reason(stop)})" if stop_reason(stop) else ""
        print(f"\nr2bc teach: stopped{why}; {demonstrations(session.demos)} {'is' if session.demos == 1 else 'are'} "
              f"safe in {folder}. "
              "Rerun the same command to go on.", file=sys.stderr)
        return
    scores = session.scores.get(session.version)
    score = scores and scores["normalized_score"]
    summary = (f"; normalized score {score:.3f}" if score is not None else f"; return {scores['return']:.3f} (no "
               "normalized score: the expert returns what random does)") if scores else ""
    print(f"session {folder}: {demonstrations(session.demos)}, policies v{session.version}{summary}")
