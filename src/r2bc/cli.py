"""The ``r2bc`` command.

    r2bc                                   the default: a small R2BC vs JBC comparison on navigation
    r2bc train --task T --method M ...     one experiment into a run folder (resumes if the folder exists)
    r2bc expert train --task T             train a MAPPO expert with BenchMARL
    r2bc expert eval --task T              the expert's return and success beside random and VMAS's heuristic
    r2bc teach --task T --session DIR      the teaching studio: a person teaches the team in the browser
    r2bc eval DIR                          score a session's policies on the 50 evaluation episodes
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from pathlib import Path

from r2bc.methods import METHODS

TASK_HELP = ("navigation, balance, buzz_wire, transport (the paper's simulated tasks), robot_navigation or "
             "block_pushing (differential-drive robots, r2bc/robot), vmas:<scenario> (any VMAS scenario, with "
             "--agents, --horizon, --scenario-arg), or a task file (.json)")


def _add_task_args(parser, default=None, many: bool = False, required: bool = False, help: str = TASK_HELP):
    parser.add_argument("--task", default=default, nargs="+" if many else None, required=required, help=help)
    group = parser.add_argument_group("any VMAS scenario (--task vmas:<scenario>)")
    group.add_argument("--agents", type=int, default=None, help="agents (default: the scenario's own)")
    group.add_argument("--horizon", type=int, default=None, help="steps per episode (default 100)")
    group.add_argument("--scenario-arg", action="append", default=[], metavar="KEY=VALUE",
                       help="a scenario kwarg (repeat for more): numbers, true/false or text")
    group.add_argument("--success", default=None,
                       help="done (default: VMAS's done()) or attr:<scenario attribute giving a bool per env>")


def _resolve_task(name: str, args) -> str:
    """--task plus --agents / --horizon / --scenario-arg -> the task's canonical name (what run folders store)."""
    from r2bc.tasks import _parse_vmas_name, _value, get_task, task_from_file, vmas_task_name

    if name.endswith(".json"):
        if not Path(name).is_file():
            raise FileNotFoundError(f"no task file {name}")
        name = task_from_file(name)
    if not name.startswith("vmas:"):
        if args.scenario_arg or args.success:
            raise ValueError(f"--scenario-arg and --success are for vmas:<scenario> tasks; {name} is a named task "
                             f"with its own settings (--agents and --horizon change its team size and horizon)")
        if args.agents is not None or args.horizon is not None:
            base = get_task(name.partition("[")[0])
            name = (f"{base.name}[agents={args.agents if args.agents is not None else base.n_agents},"
                    f"horizon={args.horizon if args.horizon is not None else base.horizon}]")
        return get_task(name).name
    scenario, settings = _parse_vmas_name(name)
    for item in args.scenario_arg:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--scenario-arg {item!r} is not KEY=VALUE")
        settings[key] = _value(value)
    agents = args.agents if args.agents is not None else settings.pop("agents", None)
    horizon = args.horizon if args.horizon is not None else settings.pop("horizon", None)
    success = args.success or settings.pop("success", None)
    canonical = vmas_task_name(scenario, agents, horizon, settings, success)
    get_task(canonical)  # probe it now: a bad scenario, kwarg or agent count is a one-line error here
    return canonical


def _resolve_tasks(args) -> None:
    if isinstance(args.task, list):
        args.task = [_resolve_task(t, args) for t in args.task]
    elif args.task is not None and args.task != "all":
        args.task = _resolve_task(args.task, args)


def _expert_train(args) -> None:
    _resolve_tasks(args)
    from r2bc.experts.mappo import MappoSettings, train_expert
    from r2bc.tasks import check_device, get_task

    task = get_task(args.task)
    settings = MappoSettings(frames=args.frames, lr=args.lr, seed=args.seed, entropy_coef=args.entropy_coef,
                             n_envs=args.n_envs, frames_per_iter=args.frames_per_iter,
                             init_from_heuristic=args.init_from_heuristic, init_from=args.init_from,
                             init_std=args.init_std, heuristic_gain=args.heuristic_gain,
                             minibatch_size=args.minibatch_size)
    card = train_expert(task, settings, out=args.out, work_dir=args.work_dir, resume=args.resume,
                        device=check_device(args.device))
    print(json.dumps(card, indent=2))


def _expert_eval(args) -> None:
    _resolve_tasks(args)
    from r2bc.experts import load_expert
    from r2bc.report import expert_table
    from r2bc.tasks import TASKS, get_task, observation_size

    from r2bc.experts import expert_path

    names = list(TASKS) if args.task == "all" else [args.task]
    if args.checkpoint and len(names) > 1:
        raise ValueError("--checkpoint scores one checkpoint: give its --task too")
    rows = []
    for name in names:
        task = get_task(name)
        if args.task == "all" and not expert_path(task).exists():
            print(f"{name}: no shipped expert; train one with `r2bc expert train --task {name}`", file=sys.stderr)
            continue
        checkpoint = Path(args.checkpoint) if args.checkpoint else expert_path(task)
        expert = load_expert(task, checkpoint, obs_dim=observation_size(task))
        rows.append(expert_table(task, expert, checkpoint))
    from r2bc.report import format_expert_rows

    print(format_expert_rows(rows))


def _demonstrator_spec(args):
    from r2bc.demonstrators import DemonstratorSpec, Imperfections

    return DemonstratorSpec(args.demonstrator, Imperfections(
        reaction_delay=args.reaction_delay, stick_noise=args.stick_noise, attention=args.attention,
        attention_period=args.attention_period, seed=args.noise_seed))


def _add_demonstrator_args(parser, default: str, kinds: str) -> None:
    parser.add_argument("--demonstrator", default=default, help=kinds)
    parser.add_argument("--expert", default=None,
                        help="expert checkpoint (.pt): the score's 1 and the expert demonstrator "
                             "(default: the one shipped for the task)")
    group = parser.add_argument_group("simulated person (imperfections of the expert or heuristic demonstrator)")
    group.add_argument("--reaction-delay", type=float, default=0.0, help="seconds from a state to the response")
    group.add_argument("--stick-noise", type=float, default=0.0, help="std of noise on each stick axis (full = 1)")
    group.add_argument("--attention", type=int, default=0,
                       help="joint demonstrations: sticks attended to at a time (0: all)")
    group.add_argument("--attention-period", type=float, default=2.0, help="seconds between attention shifts")
    group.add_argument("--noise-seed", type=int, default=0, help="seed of the simulated person's noise")


def _train(args) -> None:
    _resolve_tasks(args)
    from r2bc.run import RunConfig, run_experiment

    budget, task, expert = args.budget, args.task, args.expert
    if args.demos:
        from r2bc.run import session_size
        from r2bc.studio.session import Session

        session_config = Session.load_config(Path(args.demos))
        task, expert = session_config.task, expert or session_config.expert
        budget = budget or session_size(Path(args.demos))
    config = RunConfig(task=task, methods=args.method, budget=budget or 96, seeds=args.seeds,
                       eval_every=args.eval_every, k=args.k, hidden=tuple(args.hidden), expert=expert,
                       demonstrator=_demonstrator_spec(args), demos=args.demos, device=args.device)
    out = Path(args.out) if args.out else Path("runs") / config.default_name()
    run_experiment(config, out, progress=not args.quiet)


def _teach(args) -> None:
    _resolve_tasks(args)
    try:
        from r2bc.studio.app import run_teach
    except ImportError as exc:
        raise ValueError(f"the studio needs the studio extra ({exc.name} is missing): "
                         "pip install -e '.[studio]'") from None
    run_teach(args)


def _export(args) -> None:
    from r2bc.robot.export import run_export

    run_export(args)


def _deploy(args) -> None:
    from r2bc.robot.deploy import run_deploy

    run_deploy(args)


def _eval(args) -> None:
    from r2bc.studio.app import run_eval

    run_eval(args)


def _sweep(args) -> None:
    _resolve_tasks(args)
    from r2bc.report import write_report
    from r2bc.sweep import SweepFailed, run_sweep

    out = Path(args.out or f"results/{args.profile}")
    try:
        run_sweep(args.profile, out, tasks=args.task, progress=not args.quiet, engine=args.engine,
                  address=args.address, device=args.device)
    except SweepFailed as exc:
        print(f"r2bc sweep: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
    print(f"report: {write_report(out, command=shlex.join(['r2bc', *args.argv]))}")


def _report(args) -> None:
    from r2bc.report import write_report

    print(f"report: {write_report(Path(args.results))}")


DEVICE_HELP = ("where VMAS simulates the episodes and the fits train: cpu (default) or cuda[:index]; the policies "
               "act and the buffers live on the CPU")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="r2bc", description="Round-Robin Behavior Cloning on VMAS tasks.")
    sub = parser.add_subparsers(dest="command")

    train = sub.add_parser("train", help="run methods on a task and write a run folder")
    _add_task_args(train, "navigation")
    train.add_argument("--method", nargs="+", default=["r2bc", "jbc", "dec_jbc"],
                       help="one or more of: " + "; ".join(f"{m.name} ({m.description})" for m in METHODS.values()))
    train.add_argument("--budget", type=int, default=None,
                       help="demonstration episodes per training seed (default 96, or all of --demos)")
    train.add_argument("--seeds", type=int, default=3, help="training seeds, run as one batch")
    train.add_argument("--eval-every", type=int, default=24, help="demonstrations between two evaluations")
    train.add_argument("--k", type=int, default=1, help="R2BC update frequency: refit every k rounds")
    train.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="MLP hidden sizes")
    train.add_argument("--out", default=None, help="run folder (default runs/<task>-<methods>-b<budget>-s<seeds>)")
    train.add_argument("--quiet", action="store_true", help="no progress bars")
    train.add_argument("--device", default="cpu", help=DEVICE_HELP)
    train.add_argument("--demos", default=None,
                       help="a joint studio session: train jbc / dec_jbc on its recorded demonstrations")
    _add_demonstrator_args(train, "expert", "expert (default) or heuristic (VMAS's); with any imperfection "
                                            "below, seen through a simulated person")
    train.set_defaults(func=_train)

    teach = sub.add_parser("teach", help="the teaching studio: teach the team in the browser, one robot at a time")
    _add_task_args(teach, "navigation")
    teach.add_argument("--session", default=None, help="session folder (default sessions/<task>-<mode>); "
                                                       "rerun the same command to resume it")
    teach.add_argument("--mode", default="round-robin",
                       help="round-robin (R2BC: one robot per episode, in turn) or joint (drive every robot: the "
                            "demonstrations JBC and decentralized JBC train on)")
    teach.add_argument("--seed", type=int, default=0, help="training seed: the initial states of r2bc train's seed")
    teach.add_argument("--k", type=int, default=1, help="refit every k rounds")
    teach.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="MLP hidden sizes")
    teach.add_argument("--host", default="127.0.0.1",
                       help="address to listen on (0.0.0.0: reachable over the LAN, e.g. from a phone; a warning)")
    teach.add_argument("--port", type=int, default=8765, help="port (0: any free one)")
    teach.add_argument("--open", action="store_true", help="open the page in this machine's browser")
    teach.add_argument("--speed", default="1", help="simulated seconds per second: 1 real time, 0.5 slow motion; "
                                                    "max: as fast as a simulated demonstrator answers")
    teach.add_argument("--countdown", type=float, default=None, help="seconds of 3-2-1 before each episode")
    teach.add_argument("--budget", type=int, default=None,
                       help="stop once the session holds this many demonstrations (refit and scored)")
    teach.add_argument("--async-refits", action="store_true",
                       help="do not wait for refits: continue on the current policies (not Algorithm 1)")
    teach.add_argument("--interventions", type=int, default=2, help="watch and intervene: takeovers per episode")
    teach.add_argument("--intervention-seconds", type=float, default=3.0, help="... each at most this long")
    teach.add_argument("--keep-interventions", action="store_true",
                       help="intervened steps join that robot's buffer (flagged as interventions)")
    teach.add_argument("--import-deployment", nargs="+", default=None, metavar="LOG",
                       help="r2bc deploy logs (DIR/deployments/deployment_NNNNN.parquet) whose takeovers become "
                            "demonstrations of the robots taken over, then teach on")
    _add_demonstrator_args(teach, "person", "person (default: you, at the page), or expert / heuristic: a "
                                            "simulated person that drives through the page's own messages")
    teach.set_defaults(func=_teach)

    export = sub.add_parser("export", help="a run's or a session's policies as plain arrays for robots (numpy runtime)")
    export.add_argument("source", help="a run folder's method folder (runs/x/r2bc), a session folder or a policy.pt")
    export.add_argument("--out", required=True, help="folder to write (robot_<i>.npz or joint.npz, contract.json)")
    export.add_argument("--seed-index", type=int, default=0, help="which training seed of a multi-seed run")
    export.add_argument("--onnx", action="store_true", help="also write ONNX files (the onnx extra)")
    export.set_defaults(func=_export)

    deploy = sub.add_parser("deploy", help="run exported policies on robots (rosbridge) or the simulated arena")
    deploy.add_argument("folder", help="a folder r2bc export wrote")
    deploy.add_argument("--link", default="sim", choices=["sim", "rosbridge"])
    deploy.add_argument("--steps", type=int, default=None, help="control periods (default: the task's horizon)")
    deploy.add_argument("--interventions", type=int, default=None,
                        help="takeovers the supervisor may make (the paper: 0, 1 or 2; default 0, or 2 with "
                             "--studio)")
    deploy.add_argument("--intervention-seconds", type=float, default=3.0)
    deploy.add_argument("--expert", default=None,
                        help="without --studio the scripted supervisor drives with this expert (default: shipped)")
    deploy.add_argument("--log", default=None,
                        help="Parquet log (default FOLDER/deployments/deployment_NNNNN.parquet, the next free)")
    deploy.add_argument("--seed", type=int, default=0, help="sim: the initial configuration (--studio: of run 1)")
    group = deploy.add_argument_group("the studio's page (--studio): watch the arena live, take over a robot")
    group.add_argument("--studio", action="store_true",
                       help="serve the page; the person at it is the supervisor (RB / Shift held: take over)")
    group.add_argument("--runs", type=int, default=None, help="stop after this many deployments (default: Ctrl-C)")
    group.add_argument("--host", default="127.0.0.1")
    group.add_argument("--port", type=int, default=8765)
    group.add_argument("--open", action="store_true", help="open the page in the default browser")
    deploy.add_argument("--realtime", action="store_true", help="sim: keep to the control period in wall time")
    group = deploy.add_argument_group("sim-to-real perturbations (--link sim)")
    group.add_argument("--actuation-noise", type=float, default=0.0, help="relative std of executed velocities")
    group.add_argument("--actuation-lag", type=int, default=0, help="control periods of command lag")
    group.add_argument("--tracking-noise", type=float, default=0.0, help="std of tracked positions (m)")
    group.add_argument("--dropped-frames", type=float, default=0.0, help="probability a pose is not updated")
    group.add_argument("--box-drag", type=float, default=None, help="the box's drag (VMAS default 0.25)")
    group = deploy.add_argument_group("rosbridge (--link rosbridge)")
    group.add_argument("--url", default="ws://localhost:9090", help="the rosbridge server")
    group.add_argument("--robot-ids", nargs="+", default=["1", "2", "3"], help="ids in the profile's topic names")
    group.add_argument("--profile", default=None, help="robot profile: hero or a JSON file")
    group.add_argument("--goals", nargs="+", type=float, default=None,
                       help="goal positions in metres: x1 y1 x2 y2 ... (navigation), or the box's goal x y")
    group.add_argument("--box-topic", default=None, help="block pushing: the box's pose topic")
    deploy.set_defaults(func=_deploy)

    evaluate = sub.add_parser("eval", help="score a session's policies (or a policy.pt) on the 50 evaluation episodes")
    evaluate.add_argument("target", help="a session folder or a policy file")
    evaluate.add_argument("--expert", default=None, help="expert checkpoint defining the score's 1 (policy files)")
    evaluate.set_defaults(func=_eval)

    sweep = sub.add_parser("sweep", help="tasks x methods x seeds x budgets (the paper's study), then the report")
    sweep.add_argument("--profile", default="quick", help="quick (a few minutes) or full (the paper's protocol)")
    _add_task_args(sweep, many=True, help="only these tasks (default: the paper's four); " + TASK_HELP)
    sweep.add_argument("--out", default=None, help="folder (default results/<profile>)")
    sweep.add_argument("--quiet", action="store_true")
    sweep.add_argument("--device", default="cpu", help=DEVICE_HELP)
    sweep.add_argument("--engine", default="local", choices=["local", "ray"],
                       help="local: one unit after another; ray: units (task x method) as Ray tasks on every core "
                            "(the ray extra)")
    sweep.add_argument("--address", default=None,
                       help="ray: join this cluster (e.g. ray://head:10001 or auto); the --out folder must be on a "
                            "filesystem every node sees")
    sweep.set_defaults(func=_sweep)
    report = sub.add_parser("report", help="figures and the reproduction report of a sweep folder")
    report.add_argument("--results", required=True, help="a sweep folder with results.csv")
    report.set_defaults(func=_report)

    expert = sub.add_parser("expert", help="synthetic experts (MAPPO)")
    expert_sub = expert.add_subparsers(dest="expert_command", required=True)
    et = expert_sub.add_parser("train", help="train a MAPPO expert with BenchMARL")
    _add_task_args(et, required=True)
    et.add_argument("--frames", type=int, default=1_200_000)
    et.add_argument("--lr", type=float, default=3e-4)
    et.add_argument("--entropy-coef", type=float, default=0.0)
    et.add_argument("--n-envs", type=int, default=60)
    et.add_argument("--frames-per-iter", type=int, default=6000)
    et.add_argument("--minibatch-size", type=int, default=1000)
    et.add_argument("--seed", type=int, default=0)
    et.add_argument("--out", default=None, help="checkpoint path (default: the packaged one)")
    et.add_argument("--work-dir", default=None, help="BenchMARL's folder (default expert_runs/<task>)")
    et.add_argument("--resume", action="store_true", help="continue from the latest BenchMARL checkpoint")
    et.add_argument("--device", default="cpu", help="where BenchMARL collects and trains: cpu (default) or cuda")
    et.add_argument("--init-from-heuristic", action="store_true",
                    help="start the actor from a clone of VMAS's heuristic (transport)")
    et.add_argument("--heuristic-gain", type=float, default=1.0,
                    help="scale the heuristic's actions in the clone (with --init-from-heuristic)")
    et.add_argument("--init-from", default=None, help="start the actor from this expert checkpoint (.pt)")
    et.add_argument("--init-std", type=float, default=0.4,
                    help="exploration scale when starting from a clone or a checkpoint")
    et.set_defaults(func=_expert_train)
    ee = expert_sub.add_parser("eval", help="expert vs random vs heuristic on the 50 evaluation episodes")
    _add_task_args(ee, "all", help="all (every named task with an expert) or one task; " + TASK_HELP)
    ee.add_argument("--checkpoint", default=None)
    ee.set_defaults(func=_expert_eval)
    return parser


def set_threads() -> None:
    """One torch thread unless R2BC_THREADS says otherwise.

    r2bc's tensors are small: a second thread buys little, and when the other core is busy (an expert training
    beside an experiment, CI) OpenMP's waiting turns 10-microsecond ops into milliseconds — measured 8x slower
    collection with 2 threads on a loaded 2-core machine (benchmarks/speed.py --quick: 617 vs 10,902 env-steps/s).
    """
    import torch

    torch.set_num_threads(int(os.environ.get("R2BC_THREADS", "1")))


def main(argv: list[str] | None = None) -> int:
    set_threads()
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv  # what the report says made it
    if args.command is None:  # the default job: small, meaningful, needs nothing else
        args = parser.parse_args(["train", "--task", "navigation", "--budget", "48", "--seeds", "2",
                                  "--eval-every", "12"])
    try:
        args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"r2bc: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nr2bc: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
