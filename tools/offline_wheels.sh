#!/usr/bin/env bash
# Wheels for a GPU host without internet whose Python already has torch, lightning, pandas,
# seaborn and numpy (a typical cluster or vendor image): phbench's other dependencies, at the
# versions this checkout's .venv runs, built for that host's Python.
#
#   tools/offline_wheels.sh [PYTHON_VERSION] [OUT]        # defaults: 3.12 .whl
#
# On the host, from the repository root (no pip index needed):
#   python3 -m pip install -q --no-index --no-deps --target /tmp/site OUT/*.whl
#   export PYTHONPATH=/tmp/site:src:. MUJOCO_GL=egl
#   python3 reproduce/gpu_check.py --modes eager          # then --methods r2dreamer --modes compiled
#
# dm_control's wheel (~56 MB) is repacked without what the Control Suite never loads (the
# locomotion and manipulation packages and the dog's meshes, ~100 MB unpacked), so the bundle
# is ~20 MB. antlr4-python3-runtime (Hydra's parser) is published as a source archive only; it
# is pure Python, so its wheel is built here.
set -euo pipefail
PYVER=${1:-3.12}
OUT=${2:-.whl}
cd "$(dirname "$0")/.."
PY=.venv/bin/python
[ -x "$PY" ] || { echo "offline_wheels.sh: no .venv here; run 'make install' first" >&2; exit 2; }
version() { "$PY" -c "import importlib.metadata as m; print(m.version('$1'))"; }
# What dm_control and phbench import that such an image may lack (mujoco-studio, labmaze and the
# submitit launcher are not imported by a run on the basic launcher).
PACKAGES="hydra-core omegaconf dm-control mujoco mujoco-core dm-env dm-tree glfw PyOpenGL"
mkdir -p "$OUT"
for package in $PACKAGES; do
  "$PY" -m pip download -q --no-deps --only-binary=:all: --python-version "$PYVER" \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_24_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 -d "$OUT" "$package==$(version "$package")"
done
"$PY" -m pip wheel -q --no-deps -w "$OUT" "antlr4-python3-runtime==$(version antlr4-python3-runtime)"

# Repack dm_control: drop the unused packages and assets, and their lines of RECORD.
wheel=$(ls "$OUT"/dm_control-*.whl)
"$PY" - "$wheel" <<'PYTHON'
import sys
import zipfile
from pathlib import Path

DROP = ("dm_control/locomotion/", "dm_control/manipulation/", "dm_control/suite/dog_assets/")
path = Path(sys.argv[1])
trimmed = path.with_suffix(".trimmed")
with zipfile.ZipFile(path) as src, zipfile.ZipFile(trimmed, "w", zipfile.ZIP_DEFLATED) as dst:
    for item in src.infolist():
        if item.filename.startswith(DROP):
            continue
        data = src.read(item)
        if item.filename.endswith(".dist-info/RECORD"):
            lines = data.decode().splitlines(keepends=True)
            data = "".join(line for line in lines if not line.startswith(DROP)).encode()
        dst.writestr(item, data)
trimmed.replace(path)
PYTHON
du -ch "$OUT"/*.whl | tail -1 | sed "s|total|in $OUT/ for Python $PYVER|"
