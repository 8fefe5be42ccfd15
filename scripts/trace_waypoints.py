#!/usr/bin/env python3
"""Waypoints and speed of target-task traces (`goalrl eval --trace`), one line per trace.

    scripts/trace_waypoints.py TRACE.json...

From each trace's steps: where the body ended; its speed (path length of `pos` ÷ steps);
πS's offsets g − z (`goal_world − pos` every 10th step, where a goal is set under
HIRO's schedule): their mean and std per axis, and the share with an axis within 0.1 of
the off-policy πS's bound of 10 (f pinned at tanh's saturation). Where the trace has the
off-policy critic's probe (`critic`): how much better than f's offset the grid's best offset
is by min(Q₁, Q₂) (mean and largest gap over the goals), and where the episode's last goal's best lies.
"""
import json
import statistics
import sys

BOUND = 10.0

for path in sys.argv[1:]:
    with open(path) as f:
        trace = json.load(f)
    steps = trace["steps"]
    pos = [s["pos"][:2] for s in steps]
    offs = [[s["goal_world"][d] - s["pos"][d] for d in range(2)] for s in steps[::10]]
    length = sum(((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5 for a, b in zip(pos, pos[1:]))
    pinned = sum(any(abs(o) > BOUND - 0.1 for o in off) for off in offs) / len(offs)
    axes = [
        f"{statistics.mean(o[d] for o in offs):+.1f} ± {statistics.pstdev(o[d] for o in offs):.1f}"
        for d in range(2)
    ]
    print(
        f"{path}: target {trace['target'][0]}, ends at ({pos[-1][0]:.1f}, {pos[-1][1]:.1f}), "
        f"{length / len(steps):.3f} units/step, offset x {axes[0]}, y {axes[1]}, "
        f"{pinned:.0%} with an axis at the bound"
    )
    probes = [(s["critic"], s["pos"]) for s in steps[::10] if s.get("critic")]
    if probes:
        gaps = [c["q_best"] - c["q"] for c, _ in probes]
        c, at = probes[-1]
        best = [at[d] + c["best"][d] for d in range(2)]
        print(
            f"  critics: min(Q₁, Q₂) at f's offset {statistics.mean(c['q'] for c, _ in probes):.3f} on average; "
            f"the grid's best higher by {statistics.mean(gaps):.4f} (at most {max(gaps):.4f}); "
            f"last goal's best waypoint ({best[0]:.1f}, {best[1]:.1f})"
        )
