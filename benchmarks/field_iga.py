"""One IGA field solve at the coupled scene's default resolution (scenes/electrodeformation_iga.toml: p = 3,
3,106 unknowns, the resting cell at 2 V), the former assembly against the element one, paired in one process, and
the linear solvers at this size and at about 4x the unknowns.

`.venv/bin/python -m benchmarks.field_iga [--quick] [--repeat N] [--ranks 1 2]` writes benchmarks/out/field_iga.json:
- `solve`: wall and CPU seconds (median, min, max over --repeat) of the former path (cells split at the shell's knots,
  per-point trivariate products, SuperLU: field_iga.potential.solve_potential_reference) and of the new one, split
  into geometry (octant_patches + discretise), assembly and solve; the new path's first solve (which builds the
  run's FieldOperator) and its later solves on moved membranes (the coupled run's case) are separate rows;
- `solvers`: the free system of the new assembly solved by SuperLU (COLAMD, MMD_AT_PLUS_A), PETSc MUMPS LDL^T and
  GMRES with ILU(0) / GAMG, at the default and at --scale times the elements per direction; MUMPS also on the rank
  counts of --ranks (a worker under mpirun, the matrix built on rank 0 and its rows split).
The half-cell force of each path is recorded: the two assemblies must agree to the quadrature's loss (1e-5). The
membranes are the resting cell stretched along x by 0.2 % per repeat (a voltage step's change).
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import OUT, ROOT, command_line, median, mpi_env, write_report

SCENE = ROOT / "scenes" / "electrodeformation_iga.toml"  # the coupled scene with the IGA field
VOLTAGE = 2.0


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.field_iga", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="p = 2 and a coarse field (CI smoke test)")
    p.add_argument("--repeat", type=int, default=5, help="solves per path (median)")
    p.add_argument("--scale", type=float, default=2.0,
                   help="elements per direction of the large solver case, times (2: 12,428 unknowns, 4.0x)")
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2], help="rank counts of the MUMPS rows")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--worker", type=Path, nargs=2, default=None, help=argparse.SUPPRESS)  # matrix in, timings out
    args = p.parse_args(argv)
    if args.repeat < 1 or args.scale <= 0:
        raise ValueError(f"--repeat = {args.repeat}, --scale = {args.scale}: must be >= 1 and > 0")
    return args


def _scene(quick: bool, scale: float = 1.0):
    from coupling.scene import load_scene

    overrides = (["field_iga.degree=2", "field_iga.elements_uv=6",
                 "field_iga.elements_interior=2"] if quick else [])
    scene = load_scene(SCENE, overrides)
    r = scene["field_iga"]
    for key in ("elements_uv", "elements_interior", "elements_offset", "elements_near", "elements_far"):
        r[key] = max(1, int(round(r[key] * scale)))
    return scene


def _problem(scene):
    from coupling.fields.iga import media, resolution
    from coupling.model import membrane_patch
    from field_iga.patches import fluid_frame

    reference, _ = membrane_patch(scene)
    r = scene["field_iga"]
    frame = fluid_frame(reference, tuple(scene["field_mesh"]["box_um"]), r.get("intermediate_radius_um"),
                        r.get("offset_um"))
    return reference, frame, resolution(scene), media(scene, VOLTAGE)


def _moved(reference, k):
    """The k-th membrane of a run: the resting cell stretched along x by 0.2 k %, as a voltage step does."""
    return reference.with_control_points(reference.control_points * np.array([1.0 + 2e-3 * k, 1.0, 1.0]))


def _force(solution, membrane):
    from field_iga.traction import membrane_traction
    from shell_iga.quadrature import gauss_quadrature

    q = gauss_quadrature(membrane)
    s = membrane_traction(solution, q.uv)
    a = q.weight * np.linalg.norm(np.cross(*membrane.derivatives(q.uv[:, 0], q.uv[:, 1])[1:3]), axis=1)
    return 4.0 * float(a @ s["traction"][:, 2])


def _stats(values):
    return {"median": median(values), "min": float(min(values)), "max": float(max(values)), "all": list(values)}


def time_solves(scene, repeat: int) -> dict:
    """Old and new paths alternated, `repeat` times each, on the same membranes."""
    from field_iga import operator
    from field_iga.patches import octant_patches
    from field_iga.potential import solve_potential, solve_potential_reference
    from field_iga.space import discretise

    reference, frame, res, media = _problem(scene)
    rows = {"old": [], "new_first": [], "new_cached": []}
    forces, iterations = {}, []
    operator._CACHE.clear()
    solve_potential(discretise(octant_patches(_moved(reference, -1), frame), res), media)  # the run's first solve
    for k in range(repeat):
        membrane = _moved(reference, k)
        # new_cached: the run's operator and the factorisation of the previous membrane kept; new_first: built anew
        for name in ("old", "new_cached", "new_first"):
            if name == "new_first":
                operator._CACHE.clear()
            w0, c0 = time.perf_counter(), time.process_time()
            d = discretise(octant_patches(membrane, frame), res)
            w1, c1 = time.perf_counter(), time.process_time()
            sol = (solve_potential_reference if name == "old" else solve_potential)(d, media)
            w2, c2 = time.perf_counter(), time.process_time()
            rows[name].append({"geometry_s": w1 - w0, "assembly_s": sol.timings["assembly_s"],
                               "operator_s": sol.timings.get("operator_s", 0.0), "solve_s": sol.timings["solve_s"],
                               "wall_s": w2 - w0, "cpu_s": c2 - c0, "cpu_geometry_s": c1 - c0})
            forces.setdefault(name, []).append(_force(sol, membrane))
            if name == "new_cached":
                iterations.append(sol.stats["krylov_iterations"])
    out = {"n_dof": int(d.n_dof), "nnz": int(sol.stats["nnz"]), "new_cached_krylov_iterations": iterations}
    for name, r in rows.items():
        out[name] = {key: _stats([x[key] for x in r]) for key in r[0]}
        out[name]["force_z_half_pN"] = forces[name]
    out["force_relative_difference_new_old"] = float(np.max(np.abs(np.array(forces["new_cached"])
                                                                   / np.array(forces["old"]) - 1.0)))
    out["speedup_wall_old_over_new_cached"] = out["old"]["wall_s"]["median"] / out["new_cached"]["wall_s"]["median"]
    return out


def free_system(scene):
    """The free (non-Dirichlet) system A x = b of the new assembly on the resting cell, as CSR arrays."""
    from field_iga.patches import octant_patches
    from field_iga.potential import _assemble, _check_dirichlet
    from field_iga.operator import operator_for
    from field_iga.space import discretise

    reference, frame, res, media = _problem(scene)
    d = discretise(octant_patches(reference, frame), res)
    A, rhs, fixed = _assemble(d, media, _check_dirichlet(None, media), operator_for(d), {})
    known = np.fromiter(fixed.keys(), int, len(fixed))
    x = np.zeros(d.n_dof, complex)
    x[known] = np.fromiter(fixed.values(), complex, len(fixed))
    free = np.setdiff1d(np.arange(d.n_dof), known)
    A_free = A[free]
    b = rhs[free] - A_free[:, known] @ x[known]
    return A_free[:, free].tocsr(), b


def _petsc_solve(A, b, kind, comm=None):
    """Seconds and relative residual of one PETSc solve: mumps (LDL^T), gmres_ilu, gmres_gamg (rtol 1e-10)."""
    from petsc4py import PETSc

    comm = comm or PETSc.COMM_SELF
    t0 = time.perf_counter()
    M = PETSc.Mat().create(comm=comm)
    M.setSizes(A.shape)
    M.setType("aij")
    M.setUp()
    r0, r1 = M.getOwnershipRange()
    local = A[r0:r1]
    M.setPreallocationCSR((local.indptr.astype(PETSc.IntType), local.indices.astype(PETSc.IntType)))
    M.setValuesCSR(local.indptr.astype(PETSc.IntType), local.indices.astype(PETSc.IntType), local.data)
    M.assemble()
    M.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    ksp = PETSc.KSP().create(comm=comm)
    ksp.setOperators(M)
    pc = ksp.getPC()
    if kind == "mumps":
        ksp.setType("preonly")
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
    else:
        ksp.setType("gmres")
        ksp.setGMRESRestart(200)
        ksp.setTolerances(rtol=1e-10, max_it=2000)
        pc.setType("gamg" if kind == "gmres_gamg" else ("ilu" if comm.size == 1 else "bjacobi"))
    rhs, x = M.createVecs()
    rhs.setValues(np.arange(r0, r1, dtype=PETSc.IntType), b[r0:r1])
    rhs.assemble()
    ksp.solve(rhs, x)
    seconds = time.perf_counter() - t0
    full = x.getArray().copy()
    if comm.size > 1:
        from mpi4py import MPI

        full = np.concatenate(MPI.COMM_WORLD.allgather(full))
        seconds = MPI.COMM_WORLD.allreduce(seconds, op=MPI.MAX)
    residual = float(np.linalg.norm(A @ full - b) / np.linalg.norm(b))
    return {"s": seconds, "iterations": int(ksp.getIterationNumber()), "residual": residual,
            "converged": int(ksp.getConvergedReason()) > 0}


def compare_solvers(A, b, ranks, tmp: Path) -> dict:
    from scipy.sparse.linalg import splu

    out = {"n": int(A.shape[0]), "nnz": int(A.nnz)}
    for perm in ("COLAMD", "MMD_AT_PLUS_A"):
        t0 = time.perf_counter()
        x = splu(A.tocsc(), permc_spec=perm).solve(b)
        out[f"splu_{perm}"] = {"s": time.perf_counter() - t0,
                               "residual": float(np.linalg.norm(A @ x - b) / np.linalg.norm(b))}
    for kind in ("mumps", "gmres_ilu", "gmres_gamg"):
        out[kind] = _petsc_solve(A, b, kind)
    matrix = tmp / f"system_{A.shape[0]}.pkl"
    matrix.write_bytes(pickle.dumps((A, b)))
    for n in ranks:
        result = tmp / f"mumps_{A.shape[0]}_{n}.json"
        cmd = ["mpirun", "-n", str(n), sys.executable, "-m", "benchmarks.field_iga", "--worker", str(matrix),
               str(result)]
        done = subprocess.run(cmd, cwd=ROOT, env=mpi_env(), capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"MUMPS worker on {n} rank(s) failed:\n{done.stderr[-2000:]}")
        out[f"mumps_{n}_ranks_mpirun"] = json.loads(result.read_text())
    return out


def worker(matrix: Path, result: Path) -> None:
    from petsc4py import PETSc

    A, b = pickle.loads(matrix.read_bytes())
    runs = [_petsc_solve(A, b, "mumps", PETSc.COMM_WORLD) for _ in range(3)]
    if PETSc.COMM_WORLD.rank == 0:
        result.write_text(json.dumps({"ranks": PETSc.COMM_WORLD.size, "s": _stats([r["s"] for r in runs]),
                                      "residual": runs[-1]["residual"]}))


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker is not None:
        worker(*args.worker)
        return 0
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args.out = args.out or OUT / ("field_iga_quick.json" if args.quick else "field_iga.json")
    scene = _scene(args.quick)
    report = {"case": {"scene": "scenes/electrodeformation_iga.toml", "field_iga": dict(scene["field_iga"]),
                       "voltage_V": VOLTAGE, "repeat": args.repeat}}
    report["solve"] = time_solves(scene, args.repeat)
    s = report["solve"]
    print(f"[field_iga] {s['n_dof']} unknowns: old {s['old']['wall_s']['median']:.2f} s, new first "
          f"{s['new_first']['wall_s']['median']:.2f} s, new cached {s['new_cached']['wall_s']['median']:.3f} s "
          f"(assembly {s['new_cached']['assembly_s']['median']:.3f}, solve {s['new_cached']['solve_s']['median']:.3f})"
          f"; force difference {s['force_relative_difference_new_old']:.1e}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        report["solvers"] = {}
        for label, scale in (("default", 1.0), (f"scaled_{args.scale:g}", args.scale)):
            A, b = free_system(_scene(args.quick, scale))
            report["solvers"][label] = r = compare_solvers(A, b, args.ranks, Path(tmp))
            line = "  ".join(f"{k} {v['s']:.2f} s" for k, v in r.items() if isinstance(v, dict) and "s" in v
                             and not isinstance(v["s"], dict))
            print(f"[field_iga] solvers, {r['n']} free unknowns, {r['nnz']} nonzeros: {line}  " + "  ".join(
                f"mumps {v['ranks']} ranks {v['s']['median']:.2f} s" for k, v in r.items() if k.endswith("mpirun")),
                flush=True)
    write_report(args.out, report, command_line("benchmarks.field_iga", argv))
    print(f"[field_iga] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
