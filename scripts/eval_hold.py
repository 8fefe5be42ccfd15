#!/usr/bin/env python3
"""Issue 22's statistics of periodic evaluations, one row per run directory: every evaluation
of eval.csv (return_mean, by the checkpoint's minutes), the best, the mean of the last three,
and that mean over the best (the "curve holds" ratio), then the mean ± std of the last-three
means over the runs.
    scripts/eval_hold.py runs/i22/warmup-seed-1 runs/i22/warmup-seed-2 ...
    scripts/eval_hold.py --until-min 20 RUN...   # only evaluations of checkpoints up to 20 min
"""
import csv
import statistics
import sys


def main(argv):
    until = None
    if len(argv) > 1 and argv[0] == "--until-min":
        until, argv = float(argv[1]), argv[2:]
    if not argv:
        sys.exit(__doc__)
    lasts = []
    print("| run | evaluations (minute: return) | best | mean of the last three | ÷ best |")
    print("|---|---|---|---|---|")
    for run in argv:
        with open(f"{run}/eval.csv") as f:
            rows = [r for r in csv.DictReader(f)]
        pts = [(float(r["checkpoint_wall_s"]) / 60, float(r["return_mean"])) for r in rows]
        if until is not None:
            pts = [p for p in pts if p[0] <= until + 1e-9]
        if len(pts) < 3:
            print(f"| {run} | {len(pts)} evaluations: too few | | | |")
            continue
        best = max(v for _, v in pts)
        last = statistics.mean(v for _, v in pts[-3:])
        lasts.append(last)
        evals = ", ".join(f"{m:.0f}: {v:.2f}" for m, v in pts)
        ratio = last / best if best > 0 else float("nan")
        print(f"| {run} | {evals} | {best:.2f} | **{last:.2f}** | {ratio:.2f} |")
    if len(lasts) > 1:
        print(f"\nlast-three means over {len(lasts)} runs: {statistics.mean(lasts):.2f} ± {statistics.stdev(lasts):.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
