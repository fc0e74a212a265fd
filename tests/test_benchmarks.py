"""Smoke test of the benchmarks' --quick modes through benchmarks.run_all: every report is written, carries the
machine and the command, and its numbers obey what must hold whatever the machine's speed."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.mpi  # the field and coupled smoke runs spawn mpirun -n 2
MACHINE_KEYS = {"nproc", "cpu_model", "numpy", "dolfinx", "load_average_1_5_15"}


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    done = subprocess.run([sys.executable, "-m", "benchmarks.run_all", "--quick", "--out-dir", str(out)],
                          cwd=ROOT, env=child_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return {p.stem.removesuffix("_quick"): json.loads(p.read_text()) for p in out.glob("*.json")}


def test_every_report_is_written_with_machine_and_command(reports):
    assert set(reports) == {"summary", "shell_assembly", "tweezers", "field", "field_iga", "coupled"}
    for name in ("summary", "tweezers", "field", "field_iga", "coupled"):
        assert MACHINE_KEYS <= set(reports[name]["machine"]), name
        assert f"benchmarks.{name if name != 'summary' else 'run_all'}" in reports[name]["command"]
    assert reports["summary"]["failed"] == []
    assert set(reports["summary"]["benchmarks"]) == {"shell_assembly", "tweezers", "field", "field_iga", "coupled"}


def test_tweezers_quick_report(reports):
    r = reports["tweezers"]
    assert r["final_load_pN"] == 60.0 and len(r["newton_iterations_per_step"]) == 3
    # pulling stretches the cell beyond its rest diameter 2 R = 7.82 um
    assert r["axial_um"] > 2 * 3.91
    # every Newton iteration assembles one tangent, and the clock sees no more time than the run took
    run = r["runs"][0]
    assert run["tangent_calls"] >= run["newton_iterations_total"] > 0
    assert 0 < run["assembly_with_tangent_s"] + run["assembly_residual_only_s"] < run["wall_s"]
    assert r["peak_memory_MiB"] >= r["memory_after_imports_MiB"] > 0


def test_field_quick_report_is_independent_of_solver_and_partition(reports):
    runs = reports["field"]["runs"]
    assert set(runs) == {"1", "2"}
    forces = [s["force_z_half_pN"] for r in runs.values() for s in r["solvers"].values()]
    # GAMG (rtol 1e-10) and MUMPS on 1 and 2 ranks solve one discrete problem: one traction resultant
    assert max(forces) - min(forces) < 1e-6 * abs(forces[0])
    assert forces[0] > 0  # the field pulls the top half cell towards the top electrode (+z)
    for r in runs.values():
        assert r["solvers"]["mumps"]["krylov_iterations"] == 1 <= r["solvers"]["gamg"]["krylov_iterations"]
        assert len({s["n_dofs"] for s in r["solvers"].values()}) == 1
    one, two = runs["1"]["solvers"]["gamg"], runs["2"]["solvers"]["gamg"]
    assert reports["field"]["ratios"]["speedup_2_over_1"]["assembly_and_solve_gamg"] == pytest.approx(
        one["assembly_and_solve_s"] / two["assembly_and_solve_s"])


def test_field_iga_quick_report_solves_one_system_whichever_solver(reports):
    r = reports["field_iga"]
    s = r["solve"]
    # the cached operator and the kept factorisation solve the same discrete problem as a fresh one: one force
    assert s["new_cached"]["force_z_half_pN"] == pytest.approx(s["new_first"]["force_z_half_pN"], rel=1e-9)
    assert s["n_dof"] > 0 and len(s["new_cached_krylov_iterations"]) == 1
    for label, solvers in r["solvers"].items():
        # the direct solvers reach round-off; the Krylov ones their rtol (1e-10), whatever the machine
        for name in ("splu_COLAMD", "splu_MMD_AT_PLUS_A", "mumps", "mumps_1_ranks_mpirun"):
            assert solvers[name]["residual"] < 1e-12, (label, name)
        assert solvers["gmres_ilu"]["converged"] and solvers["gmres_gamg"]["converged"], label
    assert r["solvers"]["scaled_1.5"]["n"] > r["solvers"]["default"]["n"]


def test_coupled_quick_report(reports):
    r = reports["coupled"]
    assert [s["load"] for s in r["steps"]] == [0.25, 0.5]
    assert all(n >= 1 for n in r["fixed_point_iterations_per_step"])
    assert r["split_s"]["mesh_s"] > 0 and r["split_s"]["solve_s"] > 0 and r["split_s"]["shell_s"] > 0
    # the parts are timed inside the run, so together they cannot exceed the wall time of the whole process
    assert r["split_s"]["other_s"] > 0
    assert sum(r["split_share"].values()) == pytest.approx(1.0)
    assert r["paper_table4_cpu_s"] == {"iga_p3_quoted": 4959.0, "fem_ref13_quoted": 48075.0}
    # the cases ran: remeshing calls gmsh at every fixed-point iteration, the scene's moving mesh at least once less
    # (a spring probe is one more field solve a step, on the step's mesh moved)
    remesh, move = r["cases"]["remesh"], r["cases"]["scene"]
    probes = remesh["meshes"]["spring_probes"]
    assert probes == 2 and move["meshes"]["spring_probes"] == 2
    assert remesh["meshes"] == {"gmsh_meshes": remesh["fixed_point_iterations_total"], "moved_meshes": probes,
                                "spring_probes": probes}
    assert move["meshes"]["moved_meshes"] >= 1
    assert (move["meshes"]["gmsh_meshes"] + move["meshes"]["moved_meshes"]
            == move["fixed_point_iterations_total"] + probes)
    assert r["versus_first"]["remesh"]["mesh_s_over_first"] == pytest.approx(
        remesh["split_s"]["mesh_s"] / move["split_s"]["mesh_s"])
    assert set(r["cases"]) == {"scene", "aitken", "remesh"}
    assert all(len(c["newton_iterations_per_step"]) == 2 for c in r["cases"].values())
