"""The electrical domain of Sec. 3.1 (Fig. 7 octant): a box cut by the exact NURBS membrane into the cell interior
Omega_1 and the suspending fluid Omega_2, meshed conformingly across the membrane with gmsh's OCC kernel.
"""

import functools
import signal
import threading
import time
from dataclasses import dataclass

import gmsh
import numpy as np

# gmsh 4.8 sets SIGINT to the default action when imported (a Ctrl-C then kills the process, with no record of
# where the run stopped) and gives the old handler back only at its first finalize: give it back now, so that
# coupling.stops records the interruption (a Ctrl-C inside gmsh is handled as soon as gmsh returns).
if getattr(gmsh, "oldsig", None) is not None and threading.current_thread() is threading.main_thread():
    signal.signal(signal.SIGINT, gmsh.oldsig)

from meshes.quality import MeshQualityError, check_quality, jacobian_ratio, mean_ratio
from meshes.second_order import NotAsGmsh, curve_membrane, membrane_midpoints
from meshes.simplex import simplex_order
from meshes.traces import check_traces

# Iterations per pass of gmsh's HighOrder optimiser (its default 100): see _untangle
HIGH_ORDER_ITERATIONS = 20

# Cell tags.
CELL, FLUID = 1, 2
# Facet tags: the membrane gamma, the top electrode (z = Lz), the symmetry planes and the outer insulating walls.
MEMBRANE, TOP, SYM_X, SYM_Y, SYM_Z, OUTER_X, OUTER_Y = 10, 20, 31, 32, 33, 41, 42
FACET_TAGS = (MEMBRANE, TOP, SYM_X, SYM_Y, SYM_Z, OUTER_X, OUTER_Y)

# Plane (axis, at the far side?) -> facet tag.
_PLANE_TAGS = {(0, False): SYM_X, (1, False): SYM_Y, (2, False): SYM_Z,
               (0, True): OUTER_X, (1, True): OUTER_Y, (2, True): TOP}


@dataclass(frozen=True)
class MeshStats:
    n_nodes: int
    n_cells: int
    min_quality: float  # signed mean ratio of the corner tetrahedra
    mean_quality: float
    min_jacobian_ratio: float  # min det J / max det J of the curved cells (1 at order 1)
    mesh_s: float  # wall time of build_octant_domain


@dataclass(frozen=True)
class MeshData:
    """Tagged tetrahedral mesh; cells and facets list node indices in gmsh's node order."""
    points: np.ndarray  # (n, 3) um
    cells: np.ndarray  # (n_c, 4 | 10)
    cell_tags: np.ndarray  # (n_c,) CELL | FLUID
    facets: np.ndarray  # (n_f, 3 | 6) every tagged boundary and interface facet
    facet_tags: np.ndarray  # (n_f,) one of FACET_TAGS
    order: int
    stats: MeshStats


def build_octant_domain(patch, box=(25.0, 25.0, 10.0), membrane_size=0.5, growth=0.3, max_size=4.0, order=2,
                        min_quality=0.02, msh_path=None, project=None):
    """Mesh [0, Lx] x [0, Ly] x [0, Lz] fragmented by the NURBS octant `patch` (Sec. 3.1, Fig. 7).

    The element size is membrane_size on the membrane and grows linearly, by `growth` per unit distance, up to
    max_size. Initializes and finalizes gmsh itself (so it ends any session the caller had open); call it on one
    MPI rank only. project(control points, x (n, 3)) -> (points (n, 3), (u, v) (n, 2)), the closest points of x on
    the patch with those control points (the caller's NURBS: meshes imports no shell code): given, the membrane's
    second-order nodes are placed by it as gmsh's setOrder places them (meshes.second_order), without OCC.
    """
    t0 = time.perf_counter()
    box = _check_box(box)
    _check_sizes(membrane_size, growth, max_size, order, min_quality)
    surface = _check_patch(patch, box)
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("octant_domain")
        membrane = _add_membrane(*surface)
        gmsh.model.occ.synchronize()
        check_traces(membrane)
        gmsh.model.occ.addBox(0.0, 0.0, 0.0, *box)
        gmsh.model.occ.fragment(gmsh.model.occ.getEntities(3), [(2, membrane)])
        gmsh.model.occ.synchronize()
        face_tags = _classify_faces(box)
        volume_tags = _classify_volumes(face_tags)
        for tag in FACET_TAGS:
            gmsh.model.addPhysicalGroup(2, [f for f, t in face_tags.items() if t == tag], tag)
        for tag in (CELL, FLUID):
            gmsh.model.addPhysicalGroup(3, [v for v, t in volume_tags.items() if t == tag], tag)
        _set_size_field([f for f, t in face_tags.items() if t == MEMBRANE], membrane_size, growth, max_size,
                        float(np.ptp(surface[2].reshape(-1, 3), axis=0).max()))
        try:
            gmsh.model.mesh.generate(3)
            mesh, curvature = _own_second_order(order, project, surface[2], volume_tags, face_tags)
            if mesh is None:
                gmsh.model.mesh.setOrder(order)
                mesh = _extract(volume_tags, face_tags)
                curvature = jacobian_ratio(mesh[0], mesh[1])  # once: 0.2-0.5 s a mesh
            if curvature.min() <= 0.0:
                # Curving mid-edge nodes onto a tightly curved membrane can invert thin cells: untangle them.
                mesh, curvature = _untangle(volume_tags, face_tags)
        except Exception as error:
            if type(error) is not Exception:  # gmsh's API raises plain Exception; a programming error goes through
                raise
            raise MeshQualityError(f"gmsh failed to mesh the domain: {error}") from error
        if msh_path is not None:
            gmsh.write(str(msh_path))
    finally:
        gmsh.finalize()
    points, cells, cell_tags, facets, facet_tags = mesh
    shape = mean_ratio(points, cells)
    check_quality(shape, curvature, min_quality)
    stats = MeshStats(len(points), len(cells), float(shape.min()), float(shape.mean()), float(curvature.min()),
                      time.perf_counter() - t0)
    return MeshData(points, cells, cell_tags, facets, facet_tags, order, stats)


def _own_second_order(order, project, points, volume_tags, face_tags):
    """(mesh, Jacobian ratio) at order 2 by gmsh's straight second order and the membrane's nodes curved as its
    setOrder curves them (meshes.second_order: the same nodes to 1e-13 um, 0.3-0.9 s less CPU a mesh); (None, None)
    where gmsh should curve: no projection given, or an edge where gmsh's rule leaves its plain branch."""
    if order != 2 or project is None:
        return None, None
    onto = functools.partial(project, points)  # the patch OCC has (its round-off snapped to the planes)
    membrane = [f for f, t in face_tags.items() if t == MEMBRANE]
    try:
        for face in membrane:  # decided on the first-order mesh: after setOrder the curving cannot be handed back
            membrane_midpoints(face, onto)
    except NotAsGmsh:
        return None, None
    gmsh.option.setNumber("Mesh.SecondOrderLinear", 1)
    gmsh.model.mesh.setOrder(2)
    gmsh.option.setNumber("Mesh.SecondOrderLinear", 0)
    for face in membrane:
        curve_membrane(face, onto)
    mesh = _extract(volume_tags, face_tags)
    return mesh, jacobian_ratio(mesh[0], mesh[1])


def _untangle(volume_tags, face_tags):
    """(mesh, Jacobian ratio) after gmsh's high-order untangling: its elastic analogy, then its local optimiser.

    Why these and no cheaper: the run's path needs the untangled meshes as they are (docs/coupled_floor.md, fifth
    session). Measured on the default run's 1.5 V meshes 2 and 3: HighOrder alone untangles them in 0.1-1.8 s
    instead of 2.1-3.6 s CPU, but without the elastic analogy's global move (2949 of 5568 nodes, by up to 0.026 um)
    the meshes differ by 0.02-0.03 um, the 1.5 V state by 3.7e-4 um, 104 of the 1.625 V mesh's rounded control
    coordinates change, and the 2 V state moves by 2.4e-4. What is cut keeps the meshes: the own curving instead of
    gmsh's setOrder before it (0.9 s CPU a mesh; 1.2e-8 / 6.3e-8 um from setOrder's start, gmsh's own spread across
    processes being 1e-8), and HIGH_ORDER_ITERATIONS per pass of the local optimiser (mesh 2 never reaches its
    target 0.1 and so runs every pass: 0.5 s CPU less, 4.3e-8 um from the default's 100).
    """
    gmsh.model.mesh.optimize("HighOrderElastic")
    gmsh.option.setNumber("Mesh.HighOrderIterMax", HIGH_ORDER_ITERATIONS)
    try:
        gmsh.model.mesh.optimize("HighOrder")
        mesh = _extract(volume_tags, face_tags)
        curvature = jacobian_ratio(mesh[0], mesh[1])
        if curvature.min() > 0.0:
            return mesh, curvature
    except Exception as error:
        if type(error) is not Exception:
            raise
    finally:
        gmsh.option.setNumber("Mesh.HighOrderIterMax", 100)  # gmsh's default: the fallback's
    gmsh.model.mesh.optimize("HighOrder")  # on from where the short passes stopped
    mesh = _extract(volume_tags, face_tags)
    return mesh, jacobian_ratio(mesh[0], mesh[1])


def _check_box(box):
    box = tuple(float(L) for L in box)
    if len(box) != 3 or min(box) <= 0.0:
        raise ValueError(f"box must be three positive lengths (Lx, Ly, Lz), got {box}")
    return box


def _check_sizes(membrane_size, growth, max_size, order, min_quality):
    if not 0.0 < membrane_size <= max_size:
        raise ValueError(f"membrane_size={membrane_size} must be positive and at most max_size={max_size}")
    if growth <= 0.0:
        raise ValueError(f"growth={growth} must be positive")
    if order not in (1, 2):
        raise ValueError(f"order={order} must be 1 or 2")
    if not 0.0 <= min_quality < 1.0:
        raise ValueError(f"min_quality={min_quality} must lie in [0, 1)")


def _check_patch(patch, box):
    """Validate the NURBS arrays; the convex-hull property puts the surface inside the box below its far faces."""
    degree = tuple(int(p) for p in patch.degree)
    points = np.asarray(patch.control_points, dtype=float)
    weights = np.asarray(patch.weights, dtype=float)
    if len(degree) != 2 or min(degree) < 1:
        raise ValueError(f"patch.degree={patch.degree} must be two degrees >= 1")
    if points.ndim != 3 or points.shape[2] != 3 or weights.shape != points.shape[:2]:
        raise ValueError(f"patch.control_points {points.shape} and patch.weights {weights.shape} do not match")
    if weights.min() <= 0.0:
        raise ValueError(f"patch.weights must be positive, min is {weights.min()}")
    knots = tuple(_knot_multiplicities(k, p, n, name)
                  for k, p, n, name in zip(patch.knots, degree, points.shape[:2], ("u", "v")))
    scale = np.abs(points).max()
    # Round-off off a symmetry plane would leave the membrane's edge a sliver away from the box face.
    points = np.where(np.abs(points) < 1e-9 * scale, 0.0, points)
    low, high = points.reshape(-1, 3).min(axis=0), points.reshape(-1, 3).max(axis=0)
    if low.min() < -1e-9 * scale or np.any(high >= np.array(box)):
        raise ValueError(f"patch control points span {low} .. {high}, not inside box {box} below its far faces")
    return degree, knots, points, weights


def _knot_multiplicities(knots, degree, n_ctrl, name):
    """Distinct knots and multiplicities of an open knot vector on [0, 1] (the form OCC takes)."""
    knots = np.asarray(knots, dtype=float)
    if (len(knots) != n_ctrl + degree + 1 or np.any(np.diff(knots) < 0.0)
            or np.any(knots[:degree + 1] != 0.0) or np.any(knots[-degree - 1:] != 1.0)):
        raise ValueError(f"patch.knots[{name}] is not an open knot vector on [0, 1] for {n_ctrl} points, "
                         f"degree {degree}: {knots}")
    distinct, counts = np.unique(knots, return_counts=True)
    if counts[1:-1].size and counts[1:-1].max() > degree:
        raise ValueError(f"patch.knots[{name}] has an interior knot of multiplicity > degree {degree}")
    return distinct.tolist(), counts.tolist()


def _add_membrane(degree, knots, points, weights):
    """The exact rational surface in OCC; gmsh lists control points with u running fastest."""
    occ = gmsh.model.occ
    n_u = points.shape[0]
    point_tags = [occ.addPoint(*x) for x in points.transpose(1, 0, 2).reshape(-1, 3)]
    surface = occ.addBSplineSurface(point_tags, n_u, degreeU=degree[0], degreeV=degree[1],
                                    weights=weights.T.ravel().tolist(), knotsU=knots[0][0], knotsV=knots[1][0],
                                    multiplicitiesU=knots[0][1], multiplicitiesV=knots[1][1])
    occ.remove([(0, t) for t in point_tags])
    return surface


def _classify_faces(box):
    """Facet tag of every face: the membrane separates two volumes; the rest lie on a plane of the box."""
    tolerance = 1e-6 * max(box)
    tags = {}
    for _, face in gmsh.model.getEntities(2):
        volumes, _ = gmsh.model.getAdjacencies(2, face)
        if len(volumes) == 2:
            tags[face] = MEMBRANE
            continue
        low, high = np.reshape(gmsh.model.getBoundingBox(2, face), (2, 3))
        planes = [(axis, bool(abs(low[axis] - box[axis]) < tolerance)) for axis in range(3)
                  if high[axis] - low[axis] < tolerance
                  and min(abs(low[axis]), abs(low[axis] - box[axis])) < tolerance]
        if len(planes) != 1:
            raise MeshQualityError(f"face {face} (bounding box {low} .. {high}) is neither the membrane nor on "
                                   f"one plane of the box; the patch does not close the octant")
        tags[face] = _PLANE_TAGS[planes[0]]
    return tags


def _classify_volumes(face_tags):
    """The fragments must be one cell interior (bounded by membrane and symmetry planes) and one fluid region."""
    volumes = [v for _, v in gmsh.model.getEntities(3)]
    if len(volumes) != 2 or MEMBRANE not in face_tags.values():
        raise MeshQualityError(f"the membrane cut the box into {len(volumes)} volumes instead of 2 "
                               f"(cell and fluid); the patch does not close the octant")
    tags = {}
    for volume in volumes:
        _, faces = gmsh.model.getAdjacencies(3, volume)
        touches_wall = any(face_tags[f] in (TOP, OUTER_X, OUTER_Y) for f in faces)
        tags[volume] = FLUID if touches_wall else CELL
    if sorted(tags.values()) != [CELL, FLUID]:
        raise MeshQualityError(f"could not tell the cell from the fluid among volumes {volumes}")
    return tags


def _set_size_field(membrane_faces, membrane_size, growth, max_size, extent):
    """h(d) = min(membrane_size + growth d, max_size) with d the distance to the membrane (Distance + Threshold)."""
    field = gmsh.model.mesh.field
    distance = field.add("Distance")
    field.setNumbers(distance, "SurfacesList", membrane_faces)
    # The distance is measured to a sampling of the surface: sample it finer than the membrane mesh.
    field.setNumber(distance, "NumPointsPerCurve", int(min(400, max(20, 4 * extent / membrane_size))))
    threshold = field.add("Threshold")
    field.setNumber(threshold, "InField", distance)
    field.setNumber(threshold, "SizeMin", membrane_size)
    field.setNumber(threshold, "SizeMax", max_size)
    field.setNumber(threshold, "DistMin", 0.0)
    field.setNumber(threshold, "DistMax", (max_size - membrane_size) / growth)
    field.setAsBackgroundMesh(threshold)
    for option in ("MeshSizeExtendFromBoundary", "MeshSizeFromPoints", "MeshSizeFromCurvature"):
        gmsh.option.setNumber(f"Mesh.{option}", 0)
    gmsh.option.setNumber("Mesh.MeshSizeMax", max_size)


def _elements(dim, entity_tags):
    """Node tags (n_e, n_nodes) and the physical tag of every element of the entities (one simplex type each)."""
    blocks, tags = [], []
    for entity, tag in entity_tags.items():
        types, _, nodes = gmsh.model.mesh.getElements(dim, entity)
        if len(types) != 1:
            raise MeshQualityError(f"entity ({dim}, {entity}) holds element types {list(types)}, not one simplex")
        _, _, _, n_nodes, _, _ = gmsh.model.mesh.getElementProperties(types[0])
        simplex_order(dim, n_nodes)
        blocks.append(np.asarray(nodes, dtype=np.int64).reshape(-1, n_nodes))
        tags.append(np.full(len(blocks[-1]), tag, dtype=np.int32))
    return np.vstack(blocks), np.concatenate(tags)


def _extract(volume_tags, face_tags):
    """Plain arrays of the generated mesh, node tags renumbered to 0-based indices of the points used by cells."""
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    node_tags = node_tags.astype(np.int64)
    cells, cell_tags = _elements(3, volume_tags)
    facets, facet_tags = _elements(2, face_tags)
    used = np.unique(cells)
    index = np.full(max(node_tags.max(), used.max()) + 1, -1, dtype=np.int64)
    index[used] = np.arange(len(used))
    position = np.full_like(index, -1)
    position[node_tags] = np.arange(len(node_tags))
    points = coords.reshape(-1, 3)[position[used]]
    if np.any(index[facets] < 0):
        raise MeshQualityError("a boundary facet uses a node that belongs to no tetrahedron")
    return points, index[cells], cell_tags, index[facets], facet_tags
