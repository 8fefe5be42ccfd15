#!/usr/bin/env python3
"""Training success rate and return of target-task runs, per 1 M env steps, and the share of
episodes that moved a block where metrics.csv has it (AntPush, AntFall).

    scripts/success_by_steps.py RUN_DIR...

Each window's figure is the episode-weighted mean of metrics.csv's success_pct and
return_mean over the report rows whose env_steps fall in it (the training targets, with
exploration: not HIRO's statistic, which is eval.csv's).
"""
import csv
import sys

WINDOW = 1_000_000

for run in sys.argv[1:]:
    with open(f"{run}/metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["success_pct"]]
    cells = []
    lo = 0
    while True:
        w = [r for r in rows if lo <= float(r["env_steps"]) < lo + WINDOW]
        if not w:
            break
        eps = sum(float(r["episodes"]) for r in w) or 1.0
        success = sum(float(r["success_pct"]) * float(r["episodes"]) for r in w) / eps
        ret = sum(float(r["return_mean"]) * float(r["episodes"]) for r in w) / eps
        cell = f"{lo / 1e6:.0f}M: {success:.0f}% / {ret / 1000:.1f}k"
        moved = [r for r in w if r.get("block_moved_pct")]
        if moved:
            eps_m = sum(float(r["episodes"]) for r in moved) or 1.0
            cell += f" / moved {sum(float(r['block_moved_pct']) * float(r['episodes']) for r in moved) / eps_m:.0f}%"
        cells.append(cell)
        lo += WINDOW
    print(run, " ".join(cells))
