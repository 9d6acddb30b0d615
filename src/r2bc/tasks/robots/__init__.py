"""The robot tasks (paper section VI): differential-drive robots in VMAS, shaped like the paper's HeRo+ team.

    profiles.py    every number about the physical robots and the arena, as configuration
    scenarios.py   the VMAS scenarios (robot navigation, block pushing)
    observe.py     the one observation builder, for the simulator and for tracked poses (a link's Reading)
    heuristics.py  scripted controllers (a demonstrator that needs no training)
"""
