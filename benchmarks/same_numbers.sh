#!/usr/bin/env bash
# Do two checkouts of r2bc give the same numbers? Runs one fixed set of commands with each checkout's source
# (PYTHONPATH=<checkout>/src, this venv's packages) and compares what they write, file by file:
#   8 methods on navigation, R2BC and JBC on robot navigation, a simulated person (heuristic, delay, noise) on
#   transport, an export, a simulated deployment with tracking noise and 2 scripted takeovers, r2bc eval,
#   r2bc expert eval.
#
#   git worktree add /tmp/before <rev>      # e.g. the commit before a refactoring
#   bash benchmarks/same_numbers.sh /tmp/before . /tmp/same-numbers
#
# About 15 minutes on 2 cores. Prints "same" or "DIFFERENT" per file and exits 1 if any differ.
set -euo pipefail
BEFORE=$(cd "$1" && pwd); AFTER=$(cd "$2" && pwd); OUT=${3:-/tmp/same-numbers}
PY=${PYTHON:-$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python}

run() {  # run SRC DEST
  local src=$1 dest=$2
  mkdir -p "$dest"
  (cd "$src" && export PYTHONPATH="$src/src" && R="$PY -m r2bc.cli" &&
   $R train --task navigation --method r2bc jbc dec_jbc dagger dart offline_noop offline_random central_r2bc \
      --budget 12 --eval-every 6 --seeds 2 --out "$dest/nav" --quiet > "$dest/nav.txt" 2>&1 &&
   $R train --task robot_navigation --method r2bc jbc --budget 6 --eval-every 3 --seeds 2 --out "$dest/robot" \
      --quiet > "$dest/robot.txt" 2>&1 &&
   $R train --task transport --method r2bc jbc --budget 6 --eval-every 3 --seeds 2 --out "$dest/transport" --quiet \
      --reaction-delay 0.1 --stick-noise 0.05 --demonstrator heuristic > "$dest/transport.txt" 2>&1 &&
   $R export "$dest/robot/r2bc" --out "$dest/exported" > "$dest/export.txt" 2>&1 &&
   $R deploy "$dest/exported" --link sim --tracking-noise 0.005 --interventions 2 --log "$dest/deploy.parquet" \
      > "$dest/deploy.txt" 2>&1 &&
   $R eval "$dest/nav/r2bc/policy.pt" > "$dest/eval.txt" 2>&1 &&
   $R expert eval --task navigation > "$dest/expert_eval.txt" 2>&1)
}

rm -rf "$OUT"
run "$BEFORE" "$OUT/before"
run "$AFTER" "$OUT/after"
"$PY" - "$OUT" <<'EOF'
import sys
from pathlib import Path

import numpy as np
import pandas as pd

out = Path(sys.argv[1])
different = 0
for name in ["nav/results.csv", "robot/results.csv", "transport/results.csv", "exported/robot_0.npz",
             "exported/robot_1.npz", "exported/robot_2.npz", "deploy.parquet"] + \
            [f"{t}.txt" for t in ("nav", "robot", "transport", "export", "deploy", "eval", "expert_eval")]:
    a, b = out / "before" / name, out / "after" / name
    if name.endswith(".parquet"):  # the numbers; the metadata records how takeovers were written
        x, y = pd.read_parquet(a), pd.read_parquet(b)
        same = list(x.columns) == list(y.columns) and all(
            np.array_equal(np.stack(x[c].to_numpy()), np.stack(y[c].to_numpy())) if x[c].dtype == object
            else np.array_equal(x[c].to_numpy(), y[c].to_numpy()) for c in x.columns)
    elif name.endswith(".txt"):  # printed lines name their own folder
        same = a.read_text().replace(str(out / "before"), "X") == b.read_text().replace(str(out / "after"), "X")
    else:
        same = a.read_bytes() == b.read_bytes()
    different += not same
    print(f"{'same' if same else 'DIFFERENT'}: {name}")
sys.exit(1 if different else 0)
EOF
