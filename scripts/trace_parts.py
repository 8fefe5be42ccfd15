"""Per archived checkpoint of a hard-attention run: the mean policy's return and goals reached
on 20 episodes, and from a trace of the first episode the attention's entropy and which parts
were attended (set/reached). Usage: trace_parts.py RUN_DIR GOALRL_BINARY OUT_DIR, where
RUN_DIR/archive/ holds checkpoints copied aside during the run (every third is evaluated)."""
import json, subprocess, sys, glob, math, collections, os
run = sys.argv[1]; exe = sys.argv[2]; outdir = sys.argv[3]
os.makedirs(outdir, exist_ok=True)
cks = sorted(glob.glob(f"{run}/archive/*.bin"))
rows = []
for ck in cks[::3]:
    v = ck.split('-')[-1].split('.')[0]
    tr = f"{outdir}/t{v}.json"
    out = subprocess.run([exe, "eval", "--checkpoint", ck, "--episodes", "20", "--json", "--trace", tr], capture_output=True, text=True)
    if out.returncode != 0:
        print(ck, out.stderr[-300:]); continue
    s = json.loads(out.stdout)
    t = json.load(open(tr))
    names = t["parts"]
    goals = []  # (choice, reached, entropy)
    cur = None
    for i, st in enumerate(t["steps"]):
        if st["weights"] and (cur is None or i == 0 or st["weights"] != t["steps"][i-1]["weights"] or t["steps"][i-1]["reached"]):
            if cur: goals.append(cur)
            w = st["weights"]; ent = -sum(p*math.log(max(p,1e-12)) for p in w)
            cur = [st["choice"], False, ent, max(w)]
        if st["reached"] and cur: cur[1] = True
    if cur: goals.append(cur)
    by = collections.defaultdict(lambda: [0,0])
    for c, r, e, m in goals:
        by[names[c] if c < len(names) else c][0] += 1; by[names[c] if c < len(names) else c][1] += r
    ent = sum(g[2] for g in goals)/max(len(goals),1); mx = sum(g[3] for g in goals)/max(len(goals),1)
    print(f"v{int(v)} steps {s['env_steps_trained']/1e6:.0f}M ret {s['return_mean']:.2f} reached% {s['goals_reached_pct']:.0f} goals {len(goals)} H(w) {ent:.2f} maxw {mx:.2f} parts " + " ".join(f"{k}:{n}/{r}" for k,(n,r) in sorted(by.items(), key=lambda x: -x[1][0])), flush=True)
