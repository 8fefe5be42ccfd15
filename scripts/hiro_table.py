#!/usr/bin/env python3
"""HIRO's statistic from goalrl run directories: per seed, the best evaluation within 10 M env
steps (eval.csv of a `run.eval_every_steps` run), then mean ± std and ± standard error over
seeds, each run's wall time, and the env steps and minutes at which it first reached HIRO's
figure.

    scripts/hiro_table.py success_pct 0.99 runs/issue21/ant_maze_hiro/seed-*
    scripts/hiro_table.py return_mean 3.02 runs/issue21/ant_gather_hiro/seed-*
    scripts/hiro_table.py --every 500000 success_pct 0.99 runs/hiro/ant_maze_td3_paced_e100k/seed-*

The metric is an eval.csv column (success_pct is a percentage: the figure is given as a rate).
With --every N only the evaluations at multiples of N env steps count: a run evaluated every
100 k steps (HIRO's policy-saving interval) scored as a coarser schedule would have scored it.
"""
import csv
import statistics
import sys
from pathlib import Path

BUDGET = 10_000_000


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def main():
    args = sys.argv[1:]
    every = None
    if args[:1] == ["--every"]:
        every, args = float(args[1]), args[2:]
    metric, figure, dirs = args[0], float(args[1]), args[2:]
    scale = 0.01 if metric == "success_pct" else 1.0
    bests = []
    print("| run | evaluations | best within 10 M steps | at env steps | wall time (min) | first reached HIRO's figure |")
    print("|---|---|---|---|---|---|")
    for d in dirs:
        evals = [r for r in rows(Path(d) / "eval.csv") if float(r["env_steps_trained"]) <= BUDGET * 1.001]
        if every:
            # A checkpoint is kept at the first update past each multiple, a few k steps on.
            evals = [r for r in evals if float(r["env_steps_trained"]) % every < 0.1 * every]
        if not evals:
            print(f"| {d} | 0 | — | — | — | — |")
            continue
        vals = [(float(r[metric]) * scale, float(r["env_steps_trained"]), float(r["checkpoint_wall_s"])) for r in evals]
        best = max(vals, key=lambda v: v[0])
        wall = float(rows(Path(d) / "metrics.csv")[-1]["wall_s"]) / 60
        first = next((v for v in vals if v[0] >= figure), None)
        reached = f"{first[1] / 1e6:.1f} M steps, {first[2] / 60:.0f} min" if first else "no"
        print(f"| {d} | {len(vals)} | {best[0]:.3f} | {best[1] / 1e6:.1f} M | {wall:.0f} | {reached} |")
        bests.append(best[0])
    if bests:
        sd = statistics.stdev(bests) if len(bests) > 1 else float("nan")
        se = sd / len(bests) ** 0.5
        print(f"\n{len(bests)} runs (give one configuration's seeds): mean {statistics.mean(bests):.3f} ± {sd:.3f} (std), ± {se:.3f} (s.e.); HIRO {figure}")


if __name__ == "__main__":
    main()
