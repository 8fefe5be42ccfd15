#!/usr/bin/env python3
"""HIRO's statistic from goalrl run directories: per seed, the best evaluation within 10 M env
steps (eval.csv of a `run.eval_every_steps` run), then mean ± std and ± standard error over
seeds, each run's wall time, and the env steps and minutes at which it first reached HIRO's
figure.

    scripts/hiro_table.py success_pct 0.99 runs/issue21/ant_maze_hiro/seed-*
    scripts/hiro_table.py return_mean 3.02 runs/issue21/ant_gather_hiro/seed-*

The metric is an eval.csv column (success_pct is a percentage: the figure is given as a rate).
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
    metric, figure, dirs = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    scale = 0.01 if metric == "success_pct" else 1.0
    bests = []
    print("| run | evaluations | best within 10 M steps | at env steps | wall time (min) | first reached HIRO's figure |")
    print("|---|---|---|---|---|---|")
    for d in dirs:
        evals = [r for r in rows(Path(d) / "eval.csv") if float(r["env_steps_trained"]) <= BUDGET * 1.001]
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
