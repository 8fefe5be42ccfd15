#!/usr/bin/env python3
"""Where a checkpoint's mean πR ends when told the way (`goalrl eval --route`), as a markdown
table: one row per route, one column per checkpoint. A diagnostic of what πR can do, not the
protocol (the routes come from the maze's layout, which the protocol's agents never see).

    scripts/route_probe.py [--episodes N] CHECKPOINT...

The routes are AntPush's: up to the target, up-left, left, right, down from the start at the
origin, and HIRO's detour round the block. Each cell is where the traced episode ends and, where
the block moved, its mean shift and the share of the N episodes (--episodes, default 1) that moved it. GOALRL names the binary
(default ./target/release/goalrl).
"""
import json
import os
import subprocess
import sys
import tempfile

ROUTES = [
    ("(0, 19), straight up", "0,19"),
    ("(−8, 8), up and left", "-8,8"),
    ("(−8, 0), left", "-8,0"),
    ("(8, 0), right", "8,0"),
    ("(0, −8), down", "0,-8"),
    ("the detour (−8, 8); (3, 8); (0, 12); (0, 19)", "-8,8;3,8;0,12;0,19"),
]


def probe(binary, checkpoint, route, episodes):
    """The traced episode's end point and the evaluation's summary."""
    with tempfile.TemporaryDirectory() as tmp:
        trace = os.path.join(tmp, "trace.json")
        out = subprocess.run(
            [binary, "eval", "--checkpoint", checkpoint, "--episodes", str(episodes), "--json",
             f"--route={route}", "--trace", trace],
            check=True, capture_output=True, text=True,
        )
        summary = json.loads(out.stdout)
        with open(trace) as f:
            end = json.load(f)["steps"][-1]["pos"][:2]
    return end, summary


def main(argv):
    episodes = 1
    if argv[:1] == ["--episodes"]:
        episodes, argv = int(argv[1]), argv[2:]
    if not argv:
        sys.exit(__doc__)
    binary = os.environ.get("GOALRL", "./target/release/goalrl")
    cols, heads = [], []
    for ckpt in argv:
        col = []
        for _, route in ROUTES:
            (x, y), s = probe(binary, ckpt, route, episodes)
            cell = f"({x:.1f}, {y:.1f})"
            if s.get("block_moved_pct", 0) > 0:
                cell += f"; block moved {s['block_shift_mean']:.1f} in {s['block_moved_pct']:.0f} %"
            col.append(cell)
        cols.append(col)
        # RUN/evals/ckpt-….bin → "RUN's last folder at N M env steps"
        run = os.path.basename(os.path.dirname(os.path.dirname(os.path.abspath(ckpt))))
        heads.append(f"{run} at {s['env_steps_trained'] / 1e6:g} M")
    print("| route | " + " | ".join(heads) + " |")
    print("|---" * (len(argv) + 1) + "|")
    for i, (name, _) in enumerate(ROUTES):
        print(f"| {name} | " + " | ".join(col[i] for col in cols) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
