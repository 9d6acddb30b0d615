"""The way to robots: export and a numpy runtime, the safety filter, links (sim, rosbridge), deployment with a
supervisor's takeovers, and the deployment's page.

    commands.py  ``r2bc export`` and ``r2bc deploy``: their options and what they run
    export.py    a run's or a session's policies as plain arrays with a contract
    runtime.py   the exported policies with numpy alone (no torch, no VMAS)
    safety.py    the filter every command passes: limits, acceleration, stale poses
    links.py     the simulated arena and rosbridge, behind one read / send / close
    deploy.py    the control loop and the scripted supervisor
    page.py      ``r2bc deploy --studio``: the arena live in the page, the person at it supervising

The robot tasks themselves (profiles, scenarios, the observation builder) are tasks: r2bc.tasks.robots.
``r2bc.robot.runtime`` imports numpy only; nothing here imports torch at package import.
"""
