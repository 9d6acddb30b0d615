"""The teaching studio: a person teaches the team in the browser, one robot at a time (``r2bc teach``).

    session.py     the session folder: schedule (Algorithm 1), demonstrations, policies, manifest, resume
    storage.py     demonstrations as Parquet, one row per agent-step, with versioned metadata
    live.py        one live episode over the shared rollout (an env of one), and the world as the page draws it
    controller.py  cards, countdowns, deadline ticks, pauses, discards, interventions, refits and scores
    worker.py      refits and evaluations in processes of their own
    protocol.py    what the page may send, validated
    server.py      FastAPI + uvicorn: the page, the token, the websocket
    simulated.py   a simulated person driving through the page's own messages
    static/        the page (canvas, gamepad, keyboard, touch stick)
"""
