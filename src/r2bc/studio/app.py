"""``r2bc teach`` and ``r2bc eval``: start a studio on a session folder, score a session's policies."""

from __future__ import annotations

import asyncio
import logging
import sys
from pathlib import Path
from typing import Optional

from r2bc.demonstrators import DemonstratorSpec
from r2bc.studio.session import Session, SessionConfig


def open_session(folder: Path, config: Optional[SessionConfig]) -> Session:
    """The session in ``folder``: created with ``config``, or resumed (``config`` None: as it was made)."""
    folder = Path(folder)
    if config is None:
        config = Session.load_config(folder)
    return Session(folder, config)


async def serve(session: Session, options, host: str = "127.0.0.1", port: int = 8765,
                demonstrator_spec: Optional[DemonstratorSpec] = None, open_browser: bool = False,
                on_ready=None) -> Session:
    """Run the studio until it is done (``options.stop_after``) or cancelled (Ctrl-C)."""
    from r2bc.studio.controller import Studio
    from r2bc.studio.server import StudioServer

    studio = Studio(session, options)
    server = StudioServer(studio, host=host, port=port)
    await server.start()
    driver = None
    try:
        await studio.start()
        if host not in ("127.0.0.1", "localhost", "::1"):
            print("\n" + "!" * 78 + f"\nWARNING: the studio listens on {host}: anyone on this network who has the "
                  "link below can\ndrive the session. Share the link only with the person teaching.\n" + "!" * 78,
                  file=sys.stderr)
        print(f"r2bc studio: {session.task.name}, {session.config.mode}, session {session.folder}")
        print(f"open {server.url}", flush=True)
        if open_browser:
            import webbrowser

            webbrowser.open(server.url)
        if on_ready is not None:
            on_ready(server)
        spec = demonstrator_spec or session.config.demonstrator
        if spec.kind != "person":
            from r2bc.experts import load_expert
            from r2bc.studio.simulated import drive

            expert = load_expert(session.task, session.config.expert, obs_dim=session.obs_dim)
            demonstrator = spec.build(session.task, expert)
            studio.demonstrator_name = demonstrator.name
            driver = asyncio.create_task(drive(server.ws_url, server.origin, server.token, demonstrator,
                                               session.task))
        await studio.done.wait()
    finally:
        if driver is not None:
            driver.cancel()
        await server.stop()
        await studio.close()
    return session


def run_teach(args) -> None:
    from r2bc.cli import _demonstrator_spec
    from r2bc.fit import FitSettings
    from r2bc.studio.controller import StudioOptions

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    spec = _demonstrator_spec(args)
    from r2bc.experts import task_slug
    from r2bc.tasks import get_task

    folder = Path(args.session or f"sessions/{task_slug(get_task(args.task))}-{args.mode}")
    config = SessionConfig(task=args.task, mode=args.mode, seed=args.seed, k=args.k, hidden=tuple(args.hidden),
                           fit=FitSettings(), expert=args.expert, demonstrator=spec,
                           interventions=args.interventions, intervention_seconds=args.intervention_seconds,
                           keep_interventions=args.keep_interventions)
    session = open_session(folder, config)
    if session.demos:
        print(f"resuming {folder}: {session.demos} demonstrations, policies v{session.version}")
    for log in args.import_deployment or []:
        entry = session.import_deployment(Path(log))
        print(f"imported {log}: {entry['takeovers']} takeovers, {sum(entry['kept_steps_per_robot'])} steps "
              f"(per robot {entry['kept_steps_per_robot']}) join the buffers from the next refit on")
    speed = 0.0 if args.speed == "max" else float(args.speed)
    if speed < 0:
        raise ValueError(f"speed must be > 0 (or max), got {args.speed}")
    if speed == 0 and spec.kind == "person":
        raise ValueError("--speed max waits for each answer: it is for a simulated demonstrator "
                         "(--demonstrator expert); a person needs real time or slow motion (e.g. --speed 0.5)")
    countdown = args.countdown if args.countdown is not None else (0.0 if speed == 0 else 3.0)
    options = StudioOptions(countdown=countdown, speed=speed, wait_for_refit=not args.async_refits,
                            stop_after=args.budget)
    try:
        asyncio.run(serve(session, options, host=args.host, port=args.port, demonstrator_spec=spec,
                          open_browser=args.open))
    except KeyboardInterrupt:
        print(f"\nr2bc teach: stopped; {session.demos} demonstrations are safe in {folder}. "
              "Rerun the same command to go on.", file=sys.stderr)
        return
    scores = session.scores.get(session.version)
    summary = f"; normalized score {scores['normalized_score']:.3f}" if scores else ""
    print(f"session {folder}: {session.demos} demonstrations, policies v{session.version}{summary}")


def run_eval(args) -> None:
    """Score a session's current policies (or a policy file) on the 50 evaluation episodes."""
    from r2bc.evaluate import evaluate, reference
    from r2bc.experts import load_expert
    from r2bc.policies import load_policy
    from r2bc.tasks import get_task, observation_size

    path = Path(args.target)
    if path.is_dir() and (path / "session.json").exists():
        session = open_session(path, None)
        if session.version == 0:
            raise ValueError(f"session {path} has no refit policies yet (it holds {session.demos} demonstrations)")
        policy_file, expert_file = session.policy_path(session.version), session.config.expert
    elif path.is_file():
        policy_file, expert_file = path, args.expert
    elif path.is_dir() and any(path.glob("*/policy.pt")):
        raise ValueError(f"{path} is a run folder: give one of its policies, e.g. {next(path.glob('*/policy.pt'))}")
    else:
        raise FileNotFoundError(f"{path} is neither a session folder nor a policy file")
    team, info = load_policy(policy_file)
    task = get_task(info["task"])
    if info["obs_dim"] != observation_size(task):
        raise ValueError(f"{policy_file} takes observations of size {info['obs_dim']}, task {task.name} has "
                         f"{observation_size(task)}")
    ref = reference(task, load_expert(task, expert_file, obs_dim=observation_size(task)))
    episodes = evaluate(task, team.act, groups=len(team.seeds))
    for i, seed in enumerate(team.seeds):
        ret = episodes.returns[i].mean().item()
        print(f"{policy_file}: seed {seed}, {info.get('demos', '?')} demonstrations: normalized score "
              f"{ref.normalize(ret):.3f} (return {ret:.3f}; random {ref.random_return:.3f}, expert "
              f"{ref.expert_return:.3f}), success {episodes.success[i].float().mean().item():.0%}")
