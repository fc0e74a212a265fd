"""Whole-cell ParaView surfaces per step, and the rest state (step 0) that opens every run's series."""
from __future__ import annotations

import numpy as np

from coupling.model import state_record
from coupling.outputs import RunOutput, mirrored_cell_surface, write_pvd
from coupling.writer import VTK_TRIANGLE, FileWriter
from shell_iga.energies import membrane_tension
from shell_iga.kinematics import current_metric, current_state, reference_geometry
from shell_iga.model import ShellModel
from shell_iga.quadrature import SurfaceQuadrature


class SurfaceWriter:
    """Whole-cell ParaView surfaces per step (the mirrored octant on a parameter grid) and their .pvd series.

    The grid has output.surface_samples_per_element points per knot span and direction plus one (43 x 43 per
    octant for p = 3 on 24 x 24), so the files grow with the shell's resolution; 0 writes no surfaces. Each point
    carries the displacement, the principal stretches lambda_1 >= lambda_2 of the membrane (square roots of the
    eigenvalues of C = A^-1 a, A and a the reference and current metrics), the relative area change
    lambda_1 lambda_2 - 1 and, given the shell's material, the mean membrane tension of its in-plane terms
    (shell_iga.energies.membrane_tension).
    """

    def __init__(self, output: RunOutput, reference, samples_per_element: int, model: ShellModel | None = None):
        self.enabled = samples_per_element > 0
        self.root = output.folder
        self.files = FileWriter(child=False)  # a coupled run on 2 ranks hands its child's (coupling.writer)
        self.entries = [(r["load"], r["surface_file"]) for r in output.rows() if r.get("surface_file")]
        if not self.enabled:
            return
        t_u, t_v = (np.linspace(0.0, 1.0, samples_per_element * (len(np.unique(k)) - 1) + 1) for k in reference.knots)
        self.u, self.v = (g.ravel() for g in np.meshgrid(t_u, t_v, indexing="ij"))
        self.shape = (t_u.size, t_v.size, 3)
        # the grid as a "quadrature" for the shell's kinematics; the metric is singular on the collapsed pole row
        # u = 0, so the kinematics take their limit there from u = 1e-6
        u = np.maximum(self.u, 1e-6)
        self.grid = SurfaceQuadrature(*reference.basis(u, self.v, nders=2), weight=np.ones_like(u),
                                      uv=np.column_stack([u, self.v]), element=np.zeros(u.size, dtype=int))
        self.reference = reference_geometry(self.grid, reference.control_points.reshape(-1, 3))
        self.X = reference.evaluate(self.u, self.v)
        self.material = None if model is None else (model.shell.params, model.shell.terms)
        (self.root / "surfaces").mkdir(exist_ok=True)

    def _membrane_fields(self, control_points) -> dict:
        s = current_state(self.grid, control_points.reshape(-1, 3))
        lam2 = np.linalg.eigvals(np.linalg.solve(self.reference.metric, current_metric(s))).real  # C: A-self-adjoint
        lam = np.sqrt(np.sort(lam2, axis=1)[:, ::-1])
        fields = {"stretch_1": lam[:, 0], "stretch_2": lam[:, 1], "area_change": lam[:, 0] * lam[:, 1] - 1.0}
        if self.material is not None:
            fields["tension_pN_per_um"] = membrane_tension(s, self.reference, *self.material)
        return fields

    def write(self, step: int, load: float, surface, point_data: dict | None = None,
              odd_in_z: tuple[str, ...] = ()) -> str | None:
        """Write the cell at this step; returns the file name (relative to the run folder) or None when off."""
        if not self.enabled:
            return None
        x = surface.evaluate(self.u, self.v)
        data = {"displacement_um": x - self.X, **self._membrane_fields(surface.control_points), **(point_data or {})}
        data = {k: v.reshape(self.shape[:2] + (-1,)) for k, v in data.items()}
        pts, tri, pdata = mirrored_cell_surface(x.reshape(self.shape), data, odd_in_z)
        name = f"surfaces/cell_{step:03d}.vtu"
        self.files.write("vtu", self.root / name, pts, tri, VTK_TRIANGLE, pdata)
        self.entries.append((load, name))
        write_pvd(self.root / "cell.pvd", self.entries)
        return name


def write_rest(output: RunOutput, surfaces: SurfaceWriter, model: ShellModel, **zeros) -> None:
    """The unloaded cell as step 0 (load 0), once per run: history.csv, the plots and cell.pvd start there."""
    if "rest" not in output.results:
        output.results["rest"] = {**state_record(model, 0, 0.0, np.zeros(model.n_dof)), **zeros,
                                  "surface_file": surfaces.write(0, 0.0, model.surface)}
