#!/usr/bin/env bash
# Install everything (idempotent) and run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/setup_engines.sh   # mono-mcs, chromium, three.js (engine tests; skip without them)
export HOME="${PRT_TEST_HOME:-$(mktemp -d)}"   # keep Blender's user config out of the real home
.venv/bin/python -m pytest -q "$@"
# Same bake on every CPU: tests/core again under each OpenBLAS kernel family (FMA or not,
# AVX or SSE); a result that leans on BLAS rounding fails one of them. Skipped when the run
# was given its own arguments (a targeted run).
if [ "$#" -eq 0 ]; then
  for core in Haswell Sandybridge Prescott; do
    echo "tests/core with OPENBLAS_CORETYPE=$core"
    OPENBLAS_CORETYPE=$core .venv/bin/python -m pytest -q -p no:cacheprovider tests/core
  done
fi
# Blender 4.5 LTS smoke (the manifest promises 4.2+): installs the built zip into bpy 4.5 / Python 3.11.
bash scripts/setup_smoke.sh
.venv311/bin/python -m pytest tests/smoke -q
