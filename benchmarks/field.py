"""The field solve around the resting cell (rbc_octant(3, 24) in the 25 x 25 x 10 um octant box, P2, about 100k
unknowns) on 1 and 2 MPI ranks: meshing, mesh distribution, assembly + solve and traction times for GAMG and MUMPS.

`.venv/bin/python -m benchmarks.field [--quick]` spawns itself under `mpirun -n 1` and `mpirun -n 2` (one worker per
rank count, each meshing once and solving with every solver on the same mesh) and writes benchmarks/out/field.json.
Times are the slowest rank's wall seconds, medians over --repeat solves; the z-force over the half cell is recorded
for every solve, so the report also shows that solver and partition leave the physics unchanged.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import OUT, ROOT, command_line, median, mpi_env, write_report

SCENE = ROOT / "scenes" / "rbc_field.toml"
BOX_UM = (25.0, 25.0, 10.0)
FULL = {"membrane_size_um": 0.1, "repeat": 1}  # 0.1 um: 50k P2 nodes, 101k unknowns of the two-field system
QUICK = {"membrane_size_um": 0.8, "repeat": 1}


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.field", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="coarse mesh (CI smoke test)")
    p.add_argument("--membrane-size", type=float, default=None, help="membrane element size [um]")
    p.add_argument("--repeat", type=int, default=None, help="solves per solver (median)")
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    p.add_argument("--solvers", nargs="+", default=["gamg", "mumps"], choices=["gamg", "mumps"])
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)  # under mpirun: partial report
    args = p.parse_args(argv)
    preset = QUICK if args.quick else FULL
    args.membrane_size = preset["membrane_size_um"] if args.membrane_size is None else args.membrane_size
    args.repeat = preset["repeat"] if args.repeat is None else args.repeat
    for name in ("membrane_size", "repeat"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')} = {getattr(args, name)}: must be > 0")
    if any(n < 1 for n in args.ranks):
        raise ValueError(f"--ranks = {args.ranks}: every rank count must be >= 1")
    return args


def worker(args) -> None:
    """One rank count: mesh on rank 0, distribute, then assemble + solve and sample tractions per solver."""
    from mpi4py import MPI

    from coupling.fields.fem import electrical_parameters
    from coupling.scene import load_scene
    from field_fem.potential import import_mesh, solve_potential
    from field_fem.traction import membrane_traction
    from meshes.domain import build_octant_domain
    from shell_iga.geometry import rbc_octant
    from shell_iga.kinematics import current_state, normal_and_area
    from shell_iga.quadrature import gauss_quadrature

    comm = MPI.COMM_WORLD

    def slowest(t0):
        return comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)

    scene = load_scene(SCENE)
    surface, _ = rbc_octant(3, 24)
    quad = gauss_quadrature(surface)
    state = current_state(quad, surface.control_points.reshape(-1, 3))
    normals, area = normal_and_area(state)
    points, area = state[:, 0], area * quad.weight

    comm.Barrier()
    t0 = time.perf_counter()
    mesh_data, error = None, None
    if comm.rank == 0:
        try:
            mesh_data = build_octant_domain(surface, box=BOX_UM, membrane_size=args.membrane_size, growth=0.3,
                                            max_size=4.0, order=2)
        except ValueError as err:
            error = str(err)
    error = comm.bcast(error)
    if error is not None:
        raise SystemExit(f"meshing failed: {error}")
    mesh_s = slowest(t0)
    stats = comm.bcast(mesh_data.stats if comm.rank == 0 else None)
    t0 = time.perf_counter()
    field_mesh = import_mesh(mesh_data, comm)
    distribute_s = slowest(t0)

    params = electrical_parameters(scene, scene["electric"]["voltage_V"])
    solvers = {}
    for solver in args.solvers:
        solve, traction, iterations, force = [], [], [], []
        for _ in range(args.repeat):
            comm.Barrier()
            t0 = time.perf_counter()
            solution = solve_potential(field_mesh, params, degree=2, solver=solver)
            solve.append(slowest(t0))
            t0 = time.perf_counter()
            sample = membrane_traction(solution, points, normals)
            traction.append(slowest(t0))
            iterations.append(int(solution.iterations))
            # four octants make the half cell z > 0 (as MembraneField.force_z_half)
            force.append(4.0 * float(sample["traction"][:, 2] @ area))
        solvers[solver] = {"assembly_and_solve_s": median(solve), "traction_s": median(traction),
                           "krylov_iterations": iterations[-1], "force_z_half_pN": force[-1],
                           "assembly_and_solve_all_s": solve, "n_dofs": int(solution.n_dofs)}
    if comm.rank == 0:
        args.worker.write_text(json.dumps({
            "ranks": comm.size, "mesh_s": mesh_s, "distribute_s": distribute_s, "n_cells": int(stats.n_cells),
            "n_nodes": int(stats.n_nodes), "min_quality": float(stats.min_quality), "n_traction_points": len(points),
            "solvers": solvers}))


def run(args, command: str) -> dict:
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.ranks:
            partial = Path(tmp) / f"ranks_{n}.json"
            cmd = ["mpirun", "-n", str(n), sys.executable, "-m", "benchmarks.field", "--worker", str(partial),
                   "--membrane-size", str(args.membrane_size), "--repeat", str(args.repeat),
                   "--solvers", *args.solvers]
            t0 = time.perf_counter()
            done = subprocess.run(cmd, cwd=ROOT, env=mpi_env(), capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"field worker on {n} rank(s) failed:\n{done.stderr[-2000:]}")
            runs[str(n)] = {**json.loads(partial.read_text()), "process_wall_s": time.perf_counter() - t0}
    report = {"case": {"geometry": "rbc_octant(3, 24)", "box_um": list(BOX_UM), "element": "P2",
                       "geometry_order": 2, "membrane_size_um": args.membrane_size, "growth": 0.3,
                       "max_size_um": 4.0, "scene": "scenes/rbc_field.toml", "repeat": args.repeat},
              "runs": runs, "ratios": ratios(runs)}
    return write_report(args.out, report, command)


def ratios(runs: dict) -> dict:
    """Speed-ups of the largest rank count over one rank, and MUMPS over GAMG time, per rank count."""
    out = {}
    if "1" in runs and len(runs) > 1:
        top = max(runs, key=int)
        one, many = runs["1"], runs[top]
        out[f"speedup_{top}_over_1"] = {
            "mesh": one["mesh_s"] / many["mesh_s"],
            **{f"assembly_and_solve_{s}": one["solvers"][s]["assembly_and_solve_s"]
               / many["solvers"][s]["assembly_and_solve_s"] for s in one["solvers"]},
            **{f"traction_{s}": one["solvers"][s]["traction_s"] / many["solvers"][s]["traction_s"]
               for s in one["solvers"]}}
    for n, r in runs.items():
        if {"gamg", "mumps"} <= set(r["solvers"]):
            out[f"mumps_over_gamg_time_{n}_ranks"] = (r["solvers"]["mumps"]["assembly_and_solve_s"]
                                                     / r["solvers"]["gamg"]["assembly_and_solve_s"])
    return out


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker is not None:
        worker(args)
        return 0
    args.out = args.out or OUT / ("field_quick.json" if args.quick else "field.json")
    report = run(args, command_line("benchmarks.field", argv))
    for n, r in report["runs"].items():
        line = "  ".join(f"{s} {v['assembly_and_solve_s']:.2f} s ({v['krylov_iterations']} it)"
                         for s, v in r["solvers"].items())
        print(f"[field] {n} rank(s): {r['solvers'][args.solvers[0]]['n_dofs']} unknowns, {r['n_cells']} cells; "
              f"mesh {r['mesh_s']:.2f} s  distribute {r['distribute_s']:.2f} s  {line}", flush=True)
    print(f"[field] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
