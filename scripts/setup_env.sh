#!/usr/bin/env bash
# Idempotent set-up: Debian's complex FEniCSx stack, a venv at .venv over Debian's Python that
# finds complex PETSc without any environment from the user, and the project in editable mode.
set -euo pipefail
cd "$(dirname "$0")/.."

PETSC_COMPLEX=/usr/lib/petscdir/petsc-complex
DEBS="python3-dolfinx-complex python3-gmsh python3-meshio python3-scipy python3-mpi4py python3-pytest \
python3-matplotlib python3-venv python3-setuptools libopenblas0-pthread python3-cairo"
# python3-cairo: Debian's python3-gi (installed with the stack) requires pycairo, and `pip check` fails without it

have_stack() {
    PETSC_DIR=$PETSC_COMPLEX /usr/bin/python3 -c \
        "import dolfinx, gmsh, meshio, scipy, mpi4py, pytest, matplotlib; import numpy as np; from petsc4py import PETSc; \
assert np.dtype(PETSc.ScalarType).kind == 'c'" >/dev/null 2>&1 \
    && dpkg -s libopenblas0-pthread python3-cairo >/dev/null 2>&1
}

if ! have_stack; then
    echo "[setup] installing Debian packages (about a minute, 1 GB)"
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $DEBS >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
    echo "[setup] creating .venv over Debian's /usr/bin/python3"
    /usr/bin/python3 -m venv --system-site-packages .venv
fi

# Debian's petsc4py.pth and dolfinx.pth pick the complex build only when PETSC_DIR is set before
# they run; a .pth in the venv's own site-packages is processed first, so `python` needs no wrapper.
SITE=$(.venv/bin/python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
echo "import os; os.environ.setdefault('PETSC_DIR', '$PETSC_COMPLEX')" > "$SITE/00_petsc_complex.pth"

# Installed means every package of pyproject.toml imports from outside the tree: an existing venv reinstalls when
# a package is added (an editable install maps only the packages it was made with).
PACKAGES=$(/usr/bin/python3 -c "import tomllib; print(','.join(tomllib.load(open('pyproject.toml', 'rb'))['tool']['setuptools']['packages']))")
if ! (cd / && "$OLDPWD/.venv/bin/python" -c "import importlib; [importlib.import_module(p) for p in '$PACKAGES'.split(',')]") >/dev/null 2>&1; then
    echo "[setup] installing the project in editable mode"
    .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
fi

# A broken requirement is reported, not fatal here: tests/test_environment.py fails on it with pip's own words, and
# the rest of the suite still runs
.venv/bin/python -m pip check >/dev/null || { echo "[setup] warning: pip check:" >&2; .venv/bin/python -m pip check >&2; }
.venv/bin/python -c "import numpy as np; from petsc4py import PETSc; import dolfinx; \
assert np.dtype(PETSc.ScalarType).kind == 'c', 'PETSc is not complex'" \
    || { echo "[setup] error: .venv/bin/python does not see complex dolfinx" >&2; exit 1; }
