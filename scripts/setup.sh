#!/usr/bin/env bash
# Fetches what a fresh checkout needs to build and run goalrl: MuJoCo 3.17.0's shared library
# (from the `mujoco` wheel) and the Gymnasium models half_cheetah.xml / ant.xml (from the
# `gymnasium` wheel), into the git-ignored .deps/. Idempotent and quiet when already done.
#
# GOALRL_MUJOCO_DIR=/path/with/libmujoco.so.3.17.0 uses a MuJoCo you already have instead.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
deps="$root/.deps"
lib="$deps/mujoco/libmujoco.so.3.17.0"
assets="$deps/assets"

fail() { echo "setup.sh: $*" >&2; exit 1; }

if [ -n "${GOALRL_MUJOCO_DIR:-}" ]; then
  [ -f "$GOALRL_MUJOCO_DIR/libmujoco.so.3.17.0" ] ||
    fail "GOALRL_MUJOCO_DIR=$GOALRL_MUJOCO_DIR has no libmujoco.so.3.17.0; point it at a MuJoCo 3.17.0 lib directory or unset it."
  mkdir -p "$deps/mujoco"
  ln -sf "$GOALRL_MUJOCO_DIR/libmujoco.so.3.17.0" "$lib"
fi

if [ -f "$lib" ] && [ -f "$assets/half_cheetah.xml" ] && [ -f "$assets/ant.xml" ]; then
  ln -sf libmujoco.so.3.17.0 "$deps/mujoco/libmujoco.so"
  exit 0
fi

command -v python3 >/dev/null || fail "python3 is missing; install Python 3 with pip (e.g. apt-get install python3 python3-pip) and rerun."
python3 -m pip --version >/dev/null 2>&1 || fail "pip is missing; install it (e.g. apt-get install python3-pip) and rerun."

wheels="$deps/wheels"
mkdir -p "$wheels" "$deps/mujoco" "$assets"
echo "setup.sh: fetching MuJoCo 3.17.0 and the Gymnasium models into .deps/ ..." >&2
python3 -m pip download -q --no-deps --only-binary=:all: --platform manylinux_2_28_x86_64 \
  --python-version 3.11 --implementation cp --abi cp311 --dest "$wheels" mujoco==3.17.0 \
  >/dev/null 2>&1 || fail "downloading the mujoco==3.17.0 wheel from PyPI failed; check the network and retry."
python3 -m pip download -q --no-deps --only-binary=:all: --dest "$wheels" gymnasium==1.4.0 \
  >/dev/null 2>&1 || fail "downloading the gymnasium==1.4.0 wheel from PyPI failed; check the network and retry."

python3 - "$wheels" "$deps" <<'PY' || fail "unpacking the wheels in .deps/wheels failed; delete .deps/ and retry."
import glob, os, sys, zipfile
wheels, deps = sys.argv[1], sys.argv[2]
def extract(pattern, member, dest):
    whl = sorted(glob.glob(os.path.join(wheels, pattern)))[-1]
    with zipfile.ZipFile(whl) as z, open(dest, "wb") as out:
        out.write(z.read(member))
extract("mujoco-3.17.0-*.whl", "mujoco/libmujoco.so.3.17.0", os.path.join(deps, "mujoco", "libmujoco.so.3.17.0"))
for name in ("half_cheetah.xml", "ant.xml"):
    extract("gymnasium-1.4.0-*.whl", f"gymnasium/envs/mujoco/assets/{name}", os.path.join(deps, "assets", name))
PY
ln -sf libmujoco.so.3.17.0 "$deps/mujoco/libmujoco.so"
echo "setup.sh: done." >&2
