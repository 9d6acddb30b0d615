"""Everything r2bc keeps on disk, written so that a crash never leaves a part of a file.

    files.py        atomic writes, versioned folders (run folders, sessions), append-only manifests
    episodes.py     episodes as Parquet, one row per agent-step, with a versioned description (sessions)
    deployments.py  deployment logs in the episodes' columns plus poses and commands

Run folders (r2bc.experiment.run), sessions (r2bc.session), exports (r2bc.robot.export) and deployment logs
all write through here.
"""
