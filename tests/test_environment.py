"""The venv's own `python` sees Debian's complex FEniCSx stack with no environment from the user."""
import os
import subprocess
import sys


def test_venv_python_imports_complex_dolfinx():
    env = {k: v for k, v in os.environ.items() if k not in ("PETSC_DIR", "PYTHONPATH")}
    code = ("import numpy as np, dolfinx; from petsc4py import PETSc; "
            "print(dolfinx.__version__, np.dtype(PETSc.ScalarType).kind)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    version, kind = out.stdout.split()
    assert kind == "c", "PETSc scalar type is not complex"
    assert version.startswith("0.")
