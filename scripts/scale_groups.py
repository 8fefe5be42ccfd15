#!/usr/bin/env python3
"""Issue 24's scale curve: one learner fed by 1, 2, 4, ... remote actor groups on loopback.

Each group is `goalrl actors --count 1 --synthetic-after R`: its actor steps physics for R
rounds of fragments, then sends those again in turn without stepping, so the groups cost
little CPU and the learner (with its gateway) is what saturates. Every group has its own
iceoryx2 root and Zenoh session, as a host would. Per group count, over the second half of the
run: trained env steps/s, the learner process's CPU, the whole machine's CPU, the mean policy
lag, and the bytes per env step both ways.

    scripts/scale_groups.py "1 2 4 8 16" [--seconds 60] [--record 50] [--config FILE]

Runs go to runs/i24/scale-CONFIG-gG (and .K for group K); a Markdown table is printed.
"""
import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def proc_cpu_s(pid):
    """User + system CPU seconds of one process (from /proc; clock ticks)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def machine_busy_s():
    """Busy CPU seconds of the whole machine, all cores (from /proc/stat)."""
    with open("/proc/stat") as f:
        ticks = [int(v) for v in f.readline().split()[1:]]
    idle = ticks[3] + ticks[4]
    return (sum(ticks[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def run(groups, a, port):
    stem = os.path.splitext(os.path.basename(a.config))[0]
    d = os.path.join("runs/i24", f"scale-{stem}-g{groups}")
    for p in [d] + [f"{d}.{k}" for k in range(groups)]:
        shutil.rmtree(p, ignore_errors=True)
    os.makedirs("runs/i24", exist_ok=True)
    listen = f"tcp/127.0.0.1:{port}"
    launched = time.time()  # metrics.csv's wall_s counts from about here
    learner = subprocess.Popen(
        [a.bin, "train", "--config", a.config, "--actors", "0", "--listen", listen,
         "--max-minutes", str(a.seconds / 60), "--set", f"run.remote_actors={groups}",
         "--seed", "1", "--run-dir", d],
        stderr=open(f"{d}.log", "w"))
    while not os.path.exists(f"{d}/secret"):
        time.sleep(0.2)
    procs = [subprocess.Popen(
        [a.bin, "actors", "--connect", listen, "--count", "1", "--secret-file", f"{d}/secret",
         "--group", f"scale-{groups}-{k}", "--run-dir", f"{d}.{k}",
         "--synthetic-after", str(a.record)],
        stderr=open(f"{d}.{k}.log", "w")) for k in range(groups)]
    start = time.time()
    samples = []
    for frac in (0.5, 0.9):
        time.sleep(max(0.0, start + frac * a.seconds - time.time()))
        pid = int(open(f"{d}/learner.pid").read().strip())
        samples.append((time.time(), proc_cpu_s(pid), machine_busy_s()))
    learner.wait()
    for p in procs:
        p.wait()
    (t1, l1, m1), (t2, l2, m2) = samples
    r = rows(f"{d}/metrics.csv")
    window = [x for x in r if t1 <= launched + float(x["wall_s"]) <= t2]
    if len(window) < 2:
        window = r[len(r) // 2:]
    steps = float(window[-1]["env_steps"]) - float(window[0]["env_steps"])
    secs = float(window[-1]["wall_s"]) - float(window[0]["wall_s"])
    lags = [float(x["lag_mean"]) for x in window if x["lag_mean"] not in ("", "nan")]
    traffic = [json.load(open(f"{d}.{k}/traffic.json")) for k in range(groups)
               if os.path.exists(f"{d}.{k}/traffic.json")]
    sent = sum(t["env_steps"] for t in traffic)
    per_step = sum(t["bytes_up"] + t["bytes_down"] for t in traffic) / sent if sent else float("nan")
    return {
        "groups": groups,
        "rate": steps / secs if secs > 0 else float("nan"),
        "learner_cpu": (l2 - l1) / (t2 - t1),
        "machine_cpu": (m2 - m1) / (t2 - t1),
        "lag": sum(lags) / len(lags) if lags else float("nan"),
        "bytes": per_step,
        "joined": len(traffic),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("counts", help='group counts, e.g. "1 2 4 8 16"')
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--record", type=int, default=50, help="rounds of real rollout per actor")
    p.add_argument("--config", default="configs/pointmass_gather_gated.toml")
    p.add_argument("--bin", default=os.environ.get("GOALRL", "./target/release/goalrl"))
    a = p.parse_args()
    os.chdir(ROOT)
    if not os.access(a.bin, os.X_OK):
        sys.exit(f"scale_groups.py: no {a.bin} (cargo build --release --locked, or set GOALRL)")
    print("| groups | trained env steps/s | learner CPU (cores) | machine CPU (cores) | mean policy lag | bytes / env step | groups that sent |")
    print("|---|---|---|---|---|---|---|")
    for i, g in enumerate(int(c) for c in a.counts.split()):
        r = run(g, a, 7700 + i)
        print(f"| {r['groups']} | {r['rate'] / 1000:.1f} k | {r['learner_cpu']:.2f} | {r['machine_cpu']:.2f} "
              f"| {r['lag']:.2f} | {r['bytes']:.1f} | {r['joined']} |", flush=True)


if __name__ == "__main__":
    main()
