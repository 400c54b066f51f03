#!/usr/bin/env bash
# Creates (or updates) the project-local Python virtual environment .venv with the packages the FMU
# tests need: fmpy (an independent FMI 2.0 importer), meshio (an independent VTK reader for the
# snapshots of `homeostat run`) and pytest, all from PyPI. Idempotent: a second
# run only checks that the pinned packages are present.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
VENV=.venv
REQUIREMENTS="fmpy==0.3.32 meshio==5.3.5 pytest"
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c 'import fmpy, meshio, pytest, sys; sys.exit(0 if fmpy.__version__ == "0.3.32" and meshio.__version__ == "5.3.5" else 1)' 2>/dev/null; then
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check $REQUIREMENTS
fi
"$VENV/bin/python" -c 'import fmpy, pytest; print("python env ready: fmpy", fmpy.__version__, "pytest", pytest.__version__)'
