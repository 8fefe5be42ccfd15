#!/usr/bin/env python3
# Needs TensorBoard (pip install tensorboard; not needed to build or test goalrl).
#   scripts/tensorboard_check.py RUN_DIR
"""Reads a goalrl run directory's event files with TensorBoard's own loader and compares them
with metrics.csv and eval.csv."""
import csv, math, sys
from pathlib import Path
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

run = Path(sys.argv[1])
for sub, csvname, prefix, stepcol in [("", "metrics.csv", "train/", "env_steps"), ("eval", "eval.csv", "eval/", "env_steps_trained")]:
    acc = EventAccumulator(str(run / sub), size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()
    tags = acc.Tags()
    rows = list(csv.DictReader(open(run / csvname)))
    checked = 0
    for col in rows[0]:
        if col == stepcol:
            continue
        tag = prefix + col
        want = [(int(float(r[stepcol])), float(r[col])) for r in rows if r[col] != ""]
        got = [(e.step, e.value) for e in acc.Scalars(tag)] if tag in tags["scalars"] else []
        assert len(got) == len(want), (tag, len(got), len(want))
        for (gs, gv), (ws, wv) in zip(got, want):
            assert gs == ws and math.isclose(gv, wv, rel_tol=1e-6, abs_tol=1e-6), (tag, gs, gv, ws, wv)
        checked += len(got)
    print(f"{run / sub}: {len(tags['scalars'])} scalar tags, {checked} values equal to {csvname}'s; tensors {tags.get('tensors')}")
    if sub == "":
        text = acc.Tensors("config")[0].tensor_proto.string_val[0].decode()
        print("config text, first lines:", text.splitlines()[:3])
