# The two commands of the README: `make demo` (main job) and `make test` (test suite).
# Each first runs scripts/setup_env.sh, which installs what is missing and is quick otherwise.
PY := .venv/bin/python
# OpenMPI refuses root without these; CI and these machines run as root.
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
# Without it mpirun follows a rank's one-line error (exit 2) by ~10 lines of its own banner; the exit code stays.
# The ranks cannot silence mpirun themselves (Open MPI 4.1: only this MCA parameter or mpirun -q does).
export OMPI_MCA_orte_execute_quiet := 1
NP ?= 2

.PHONY: setup demo test test-slow bench study
setup:
	@bash scripts/setup_env.sh

demo: setup
	mpirun -n $(NP) $(PY) -m coupling.run $(ARGS)

test: setup
	$(PY) -m pytest -q $(ARGS)

test-slow: setup
	$(PY) -m pytest -q -m slow $(ARGS)

bench: setup
	$(PY) -m benchmarks.run_all $(ARGS)

study: setup
	$(PY) -m studies.refinement $(ARGS)
