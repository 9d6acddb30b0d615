"""The teaching studio: a person teaches the team in the browser, one robot at a time (``r2bc teach``).

    commands.py    ``r2bc teach``: its options, serving the page, the simulated person's driver
    studio.py      the episode phases: cards, countdowns, deadline ticks, pauses, discards
    live.py        one live episode over the shared rollout (an env of one)
    views.py       watch and intervene (r2bc.takeovers), replay of recorded episodes
    controls.py    the session's controls and the person's remapping
    background.py  refits and scores taken in between ticks, swapped in between episodes
    jobs.py        the jobs themselves, in worker processes that end with their parent
    timing.py      real time, slow motion or lockstep; the clock; how the ticks kept time
    simulated.py   a simulated person driving through the page's own messages

The session (schedule, demonstrations, policies) is r2bc.session; the page and its server are r2bc.web.
"""
