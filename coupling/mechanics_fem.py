"""The tweezers experiment (paper Sec. 5.1) on the rotation-free triangle shell (shell_fem), for the scene key
discretization.method = "fem": coupling.mechanics.run_tweezers (the same load steps, solver and outputs) on the
triangle shell. Imports shell_fem and shell_iga only.
"""
from __future__ import annotations

from functools import partial

import numpy as np

from coupling.materials import parameter_set, resolved_material
from coupling.mechanics import run_tweezers
from coupling.model import OCTANTS, energy_terms
from coupling.outputs import RunOutput, write_pvd, write_surface_vtu
from coupling.scene import Scene
from shell_fem.mesh import octant_mesh, whole_cell_mesh
from shell_fem.model import FemShellModel, tweezers_model


def fem_model(scene: Scene) -> FemShellModel:
    g, d = scene.geometry, scene.discretization
    return tweezers_model(d.fem_elements_per_edge, g.shape, g.radius_um, parameter_set(scene.material),
                          energy_terms(scene), scene.tweezers.contact_diameter_um, d.fem_tip_grading)


def electric_fem_model(scene: Scene) -> FemShellModel:
    """The triangle shell of a coupled electric scene: the octant, no load of its own (the field's tractions are
    handed to it as nodal forces by the fixed point, coupling.scheme)."""
    g, d = scene.geometry, scene.discretization
    return FemShellModel(octant_mesh(d.fem_elements_per_edge, g.shape, g.radius_um, d.fem_tip_grading), g.shape,
                         g.radius_um, parameter_set(scene.material), energy_terms(scene))


def fem_mechanics_info(scene: Scene, model: FemShellModel) -> dict:
    mesh = model.mesh
    return {"method": "fem", "element": "basic shell triangle (Onate and Zarate 2000): constant-strain membrane, "
            "curvature from the six-node patch",
            "fem_elements_per_edge": scene.discretization.fem_elements_per_edge,
            "fem_tip_grading": scene.discretization.fem_tip_grading,
            "n_nodes": int(mesh.n_nodes), "n_triangles": int(len(mesh.triangles)), "n_dof": int(model.n_dof),
            "n_dof_unreduced": 3 * int(mesh.n_nodes), "terms": list(energy_terms(scene)),
            "material": resolved_material(model.shell.params, OCTANTS * model.shell.reference_volume)}


class FemSurfaceWriter:
    """Whole-cell ParaView surfaces per step: the octant's triangulation mirrored into the eight octants (nodes on the
    planes merged), with the displacement and the relative area change of the triangles, averaged to the nodes."""

    u = v = None  # no parameter grid: the coupled run samples no field onto these surfaces

    def __init__(self, output: RunOutput, model: FemShellModel, enabled: bool):
        self.enabled = enabled
        self.root = output.folder
        self.entries = [(r["load"], r["surface_file"]) for r in output.rows() if r.get("surface_file")]
        if not enabled:
            return
        octant = model.mesh
        self.whole = whole_cell_mesh(octant)
        index = {tuple(label): i for i, label in enumerate(octant.lattice)}
        self.source = np.array([index[tuple(np.abs(label))] for label in self.whole.lattice])
        self.sign = np.where(self.whole.lattice < 0, -1.0, 1.0)
        self.X = octant.X
        self.triangles = octant.triangles
        self.reference_area = self._areas(self.X)
        (self.root / "surfaces").mkdir(exist_ok=True)

    def _areas(self, x):
        P = x[self.triangles]
        return 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)

    def write(self, step: int, load: float, x: np.ndarray, point_data: None = None, odd_in_z: tuple = ()) -> str | None:
        """As coupling.surfaces.SurfaceWriter.write (which takes grid samples of the field, here None)."""
        if not self.enabled:
            return None
        change = self._areas(x) / self.reference_area - 1.0
        tri = self.triangles
        node_change = np.bincount(tri.ravel(), weights=np.repeat(change, 3), minlength=len(x)) \
            / np.bincount(tri.ravel(), minlength=len(x))
        points = x[self.source] * self.sign
        data = {"displacement_um": (x - self.X)[self.source] * self.sign, "area_change": node_change[self.source]}
        name = f"surfaces/cell_{step:03d}.vtu"
        write_surface_vtu(self.root / name, points, self.whole.triangles, data)
        self.entries.append((load, name))
        write_pvd(self.root / "cell.pvd", self.entries)
        return name


def fem_tweezers_setup(scene: Scene) -> tuple:
    """The triangle shell of a tweezers scene, as coupling.mechanics.iga_tweezers_setup."""
    model = fem_model(scene)
    enabled = scene.output.surface_samples_per_element > 0
    return (model, fem_mechanics_info(scene, model), lambda output: FemSurfaceWriter(output, model, enabled),
            f"fem n={scene.discretization.fem_elements_per_edge} nodes={model.mesh.n_nodes}")


run_tweezers_fem = partial(run_tweezers, setup=fem_tweezers_setup)
"""coupling.mechanics.run_tweezers on the triangle shell: 16 load steps of the bead force to F, each written."""
