"""Shared test settings.

Importing mpi4py (the field tests do, at collection) turns pytest's own process into an MPI singleton, which puts
PMIx variables into the C-level environment. A child started with the default `env=None` inherits them and its
MPI_Init then fails; `os.environ` is Python's snapshot from start-up and does not have them. So every test that
starts a process hands it `child_env()`.
"""
import os


def child_env(**extra) -> dict:
    return {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
            "OMPI_MCA_rmaps_base_oversubscribe": "1", **extra}


def assert_input_error(out, *words):
    """A finished process's bad-input ending: exit 2 and one stderr line, no traceback, holding each of words."""
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    for word in words:
        assert word in lines[0], lines[0]
