#!/usr/bin/env bash
# `goalrl bench nn` against the same πR networks in PyTorch (one thread), interleaved ROUNDS times
# in one sitting; prints one table of the best time of each side per case and their ratio
# (PyTorch ÷ goalrl: above 1 means goalrl is faster). These hosts change speed by ±40% within
# minutes, so each side's best over rounds taken side by side is what is compared.
#
#   scripts/bench_vs_torch.sh [ROUNDS]        (default 3)
#
# Needs the PyTorch venv of ../shared/peers (bash ../shared/peers/setup_venv.sh) or PEERS=DIR;
# not part of the test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
peers="${PEERS:-$root/../shared/peers}"
rounds="${1:-3}"
py="$peers/.venv/bin/python"
[[ -x "$py" ]] || { echo "no PyTorch venv at $peers/.venv (run bash $peers/setup_venv.sh)" >&2; exit 1; }
cd "$root"
cargo build --release --quiet
out="$(mktemp -d)"
for r in $(seq "$rounds"); do
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$py" "$peers/bench_net.py" --iters 300 --reps 3 --updates 10 \
    --dims 0 --out "$out/torch-$r.json" > /dev/null
  OMP_NUM_THREADS=1 "$py" -c "
import torch, time, json; torch.set_num_threads(1)
rows = []
for m, k, n, r in ((512, 512, 512, 200), (16, 128, 512, 20000)):
    a, b = torch.randn(m, k), torch.randn(k, n); [a @ b for _ in range(50)]; t = time.perf_counter()
    for _ in range(r): a @ b
    rows.append({'m': m, 'k': k, 'n': n, 'gflops': 2 * m * k * n / ((time.perf_counter() - t) / r) / 1e9})
print(json.dumps(rows))" > "$out/mm-$r.json"
  target/release/goalrl bench nn --json --scale 0.6 > "$out/ours-$r.jsonl"
done
python3 - "$out" "$rounds" <<'EOF'
import json, sys
out, rounds = sys.argv[1], int(sys.argv[2])
torch, ours, mm = {}, {}, {}
def best(d, key, v, better=min):
    d[key] = better(d.get(key, v), v)
for r in range(1, rounds + 1):
    t = json.load(open(f"{out}/torch-{r}.json"))
    for f in t["forward"]:
        best(torch, ("forward", f["H"], f["batch"]), f["us"]["actor+critic"]["median"])
    for u in t["update"]:
        if u["variant"] == "fused":
            best(torch, ("update", u["H"], u["batch"]), u["ms_per_update"]["median"] * 1e3)
    for g in json.load(open(f"{out}/mm-{r}.json")):
        best(mm, (g["m"], g["k"], g["n"]), g["gflops"], max)
    for line in open(f"{out}/ours-{r}.jsonl"):
        o = json.loads(line)
        if o["bench"] == "nn.gemm":
            if o["impl"] == "goalrl":  # the fastest of our kernels on this CPU
                best(ours, ("gemm", o["m"], o["k"], o["n"]), o["gflops"], max)
        else:
            best(ours, (o["bench"].split(".")[-1], o["hidden"], o["batch"]), o["us_per_call"])
print(f"| case | PyTorch | goalrl | PyTorch ÷ goalrl |\n|---|---|---|---|")
for key in sorted(torch):
    if key in ours:
        kind, h, b = key
        print(f"| {kind} H {h}, batch {b} | {torch[key]:.0f} µs | {ours[key]:.0f} µs | {torch[key] / ours[key]:.2f}× |")
for (m, k, n), g in sorted(mm.items()):
    o = ours.get(("gemm", m, k, n))
    if o:
        print(f"| GEMM {m}×{k} · {k}×{n} | {g:.0f} GFLOP/s | {o:.0f} GFLOP/s | {o / g:.2f} (goalrl ÷ PyTorch) |")
EOF
rm -rf "$out"
