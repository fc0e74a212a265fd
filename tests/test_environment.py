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


def test_pyproject_declares_every_third_party_import_and_pip_check_passes():
    """Each library the packages import is a declared requirement (the base list or the `fem` extra) whose lower
    bound the installed version meets, and `pip check` finds nothing broken (issue 22, item 26)."""
    import ast
    import re
    import tomllib
    import importlib
    from importlib.metadata import PackageNotFoundError, version
    from pathlib import Path

    from packaging.version import Version

    root = Path(__file__).resolve().parent.parent
    project = tomllib.loads((root / "pyproject.toml").read_text())
    requirements = project["project"]["dependencies"] + project["project"]["optional-dependencies"]["fem"]
    bounds = dict(re.fullmatch(r"([A-Za-z0-9_.-]+)>=([0-9.]+)", r).groups() for r in requirements)
    ours = set(project["tool"]["setuptools"]["packages"]) | {"benchmarks", "tests"}
    # the import name of each distribution (the rest import as they are called)
    module = {"fenics-dolfinx": "dolfinx", "distributed": "dask"}
    optional = set(project["project"]["optional-dependencies"]["cluster"])  # not installed by the set-up
    declared = {module.get(name, name) for name in set(bounds) | optional} | {"ufl", "basix", "ffcx"}  # dolfinx's
    imported = set()
    for package in project["tool"]["setuptools"]["packages"]:
        for path in (root / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else []
                imported |= {n.split(".")[0] for n in names}
    third_party = {n for n in imported - ours - set(sys.stdlib_module_names)}
    assert third_party <= declared, f"imported but not declared: {sorted(third_party - declared)}"
    for name, lower in bounds.items():
        try:
            installed = version(name)
        except PackageNotFoundError:  # Debian's gmsh.py has no pip metadata: the module's own version
            installed = importlib.import_module(module.get(name, name)).__version__
        assert Version(installed) >= Version(lower), (name, installed, lower)
    out = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
