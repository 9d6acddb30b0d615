"""The page in the browser and its server, shared by the teaching studio (r2bc.studio) and the deployment page
(r2bc.robot.page): one page, one websocket, the same security and the same controls.

    server.py    FastAPI + uvicorn: the page, the token and cookie, Origin and Host checks, the websocket
    protocol.py  what the page may send, validated before anything acts on it
    pages.py     the pages connected to a host, the default controls, the input deadman
    world.py     the world as the page draws it: geometry, poses, tracked readings, deployment replays
    static/      the page (canvas, gamepad, keyboard, touch stick)
"""
