"""quad: field-guided pure-quad remeshing of a triangle mesh (Instant Meshes style, numba).

Pipeline (one module per step):

- ``prepare``: weld, split edges longer than half the lattice spacing, vertex normals, areas,
  the per-face cross field averaged onto vertices, feature curves and their constraints;
- ``hierarchy``: multi-resolution vertex graph with colour phases;
- ``position``: the 4-PoSy position field, coarse to fine, coloured parallel Gauss-Seidel
  (optionally the vertices of singular triangles pinned at their centres);
- ``consistency`` (with ``flow``): the integer lattice offsets of the edges made globally
  consistent by a min-cost flow over the dual graph, which removes the position-field
  dislocations (QuadriFlow's step), and the lattice origins relaxed to match;
- ``extract``: lattice graph and its faces (closed, edge-manifold, oriented by construction);
- ``topology``: adjacent irregular vertices and faces cancelled by local collapses, edge removals
  and splits (the mesh stays closed, edge-manifold and oriented);
- ``cleanup``: holes at input boundaries dropped, large polygons cut, one split to pure quads;
- ``smooth``: tangential smoothing with reprojection onto the surface and feature curves, a
  tangential harmonic relaxation (sparse solves), and interior vertices moved off the surface by
  part of the chord sag so that the quads straddle it.

The lattice spacing is twice the final edge length, because the last split halves every edge;
for ``target_faces`` quads it is ``2 sqrt(area / target_faces)``.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

from crossgen.mesh import face_geometry, face_normals, vertex_normals
from crossgen.quad import (
    cleanup,
    consistency,
    extract,
    hierarchy,
    lattice,
    position,
    prepare,
    smooth,
    topology,
)
from crossgen.quad import threads as threads_mod
from crossgen.quad.edges import quad_edges
from crossgen.quad.scale import conformal_scale

__all__ = ["QUAD_FIELD_OPTIONS", "quad_field", "quad_mesh"]

log = logging.getLogger(__name__)


# The quad mesher's field (``crossgen bench quad``, ``crossgen run`` on meshes): the smoothest
# classical field, with no pull towards the principal curvature directions (like Instant Meshes'
# and QuadriFlow's own fields; feature and boundary edges still align it). Its field lines bend
# least, so the grid's quads are closer to rectangles (JR) and it has fewer singularities;
# ``classical_cross_field``'s default (curvature weight 30000) is tuned for the angular error
# against curvature instead, and stays the field of ``cross_field.npz``. Where the smoothest
# field has more singular vertices than that default one (a torus: the smoothest field of a
# surface of revolution is a mix of degenerate eigenvectors, 12 singularities on the analytic
# torus), the default is taken (:func:`quad_field`; docs/BENCHMARKS.md, "Field smoothness, JR
# and singular vertices (session 9)").
QUAD_FIELD_OPTIONS: dict = {"curvature_weight": 0.0}


def quad_field(V: np.ndarray, F: np.ndarray, default: np.ndarray | None = None) -> np.ndarray:
    """``u (f, 3)``: the cross field the quad mesher takes for the triangle mesh ``V (n, 3)``,
    ``F (f, 3)``: ``classical_cross_field(V, F, **QUAD_FIELD_OPTIONS)``, or the default
    ``classical_cross_field(V, F)`` where that one has fewer singular vertices. The default is
    not needed on a closed mesh whose smoothest field's singularities all have one sign (then
    at the Poincare-Hopf minimum: no field on the mesh has fewer). ``default (f, 3)``: that
    default field if the caller has it (``crossgen run`` does), else it is computed here."""
    from crossgen import field
    from crossgen.mesh import boundary_edges

    u = field.classical_cross_field(V, F, **QUAD_FIELD_OPTIONS)
    ids, index = field.singularities(V, F, u)
    if len(boundary_edges(F)) == 0 and (np.all(index > 0) or np.all(index < 0)):
        return u
    w = field.classical_cross_field(V, F) if default is None else np.asarray(default)
    return w if len(field.singularities(V, F, w)[0]) < len(ids) else u


def _validate(V, F, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    u = np.asarray(u, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3:
        raise ValueError("vertices must be (n, 3) with n >= 3")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise ValueError("faces must be (f, 3) triangles with f >= 1")
    if not np.issubdtype(F.dtype, np.integer):
        raise ValueError("faces must be integer indices")
    if F.min() < 0 or F.max() >= len(V):
        raise ValueError("face indices out of range")
    if u.shape != F.shape:
        raise ValueError(f"cross field u must be (f, 3) = {F.shape}, got {u.shape}")
    if not (np.isfinite(V).all() and np.isfinite(u).all()):
        raise ValueError("vertices and cross field must be finite")
    return V, F.astype(np.int64), u


def _tangent_field(V: np.ndarray, F: np.ndarray, u: np.ndarray, n=None) -> np.ndarray:
    """``u`` projected into each face plane and normalised (first edge where it vanishes);
    ``n``: the face normals, if known."""
    n = face_normals(V, F) if n is None else n
    t = u - n * np.einsum("ij,ij->i", u, n)[:, None]
    length = np.linalg.norm(t, axis=1)
    edge = V[F[:, 1]] - V[F[:, 0]]
    t = np.where((length > 1e-9)[:, None], t, edge)
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)


def _constraint_weight(Q, N, CQ, on_feature, min_cos: float = 0.94) -> np.ndarray:
    """Weight 1 on feature vertices whose cross follows the curve (within ~20 degrees) and on
    feature corners (``CQ = 0``); 0 elsewhere. A lattice line cannot follow a curve the field
    crosses, so constraining those vertices only distorts the quads around them."""
    T = np.cross(N, Q)
    align = np.maximum(np.abs(np.einsum("ij,ij->i", Q, CQ)), np.abs(np.einsum("ij,ij->i", T, CQ)))
    corner = np.linalg.norm(CQ, axis=1) < 0.5
    return (on_feature & (corner | (align > min_cos))).astype(np.float64)


def _singular_axes(V, F, E, FE, r, cell: float, which: str) -> np.ndarray:
    """Singular faces ``(f,) bool`` whose holonomy the consistency flow tracks per axis:
    ``"all"``, or ``"isolated"`` (no other singular face within ``cell``, the uniform lattice
    spacing)."""
    singular = consistency.corner_rotations(F, FE, E, r).sum(axis=1) % 4 != 0
    if which == "all" or singular.sum() < 2:
        return singular
    rows = np.flatnonzero(singular)
    centre = V[F[rows]].mean(axis=1)
    dist, _ = cKDTree(centre).query(centre, k=2)
    singular[rows[dist[:, 1] < cell]] = False
    return singular


def _singular_pins(V, F, E, FE, N, Q, S, ptr, idx, cell: float, which: str):
    """Vertices ``(k,)`` of the orientation-singular faces of the refined mesh and their
    targets ``(k, 3)``, the faces' centroids. Pinned there (a point constraint of the position
    field), the lattices of a singular face's three vertices share the lattice point at its
    centre, so the singularity sits on a lattice vertex, as MIQ rounds singular vertices to
    integer coordinates. ``which`` as in :func:`_singular_axes`; a vertex of two such faces
    takes the first one's centroid."""
    r, _, _ = consistency.edge_offsets(E, V, N, consistency.comb(ptr, idx, N, Q), V, S)
    rows = np.flatnonzero(_singular_axes(V, F, E, FE, r, cell, which))
    verts, first = np.unique(F[rows].ravel(), return_index=True)
    return verts, V[F[rows]].mean(axis=1)[first // 3]


def _consistent_origins(V, F, E, FE, N, Qc, O, S, pinned, axes=None, cell=0.0, threads=1):
    """Lattice origins ``(n, 3)`` without position-field dislocations.

    The edge offsets are made consistent (:func:`consistency.consistent_offsets`), the lattice
    points relaxed to agree with them, and each re-anchored at its lattice point nearest the
    vertex, as :func:`position.solve_positions` leaves them. ``Qc (n, 3)``: the vertex crosses
    combed, ``consistency.comb(ptr, idx, N, Q)`` (it does not depend on the origins, so
    :func:`quad_mesh` combs beside the position field). ``pinned (n,)`` weights the vertices
    whose lattice is constrained (feature curves, singular pins): they hardly move. ``threads``
    as in :func:`consistency.consistent_offsets`.
    """
    r, t, d = consistency.edge_offsets(E, V, N, Qc, O, S)
    tracked = None if axes is None else _singular_axes(V, F, E, FE, r, cell, axes)
    t, charged, remaining = consistency.consistent_offsets(
        F, FE, E, r, t, d, singular_axes=tracked, threads=threads
    )  # fmt: skip
    log.debug("offsets: %d charged triangles, %d left", charged, remaining)
    X = lattice.relax_lattice_points(E, N, Qc, O, S, t, 1e-3 + 10.0 * pinned)
    T = np.cross(N, Qc)
    dv = V - X
    return X + S[:, None] * (
        Qc * np.round(np.einsum("ij,ij->i", Qc, dv) / S)[:, None]
        + T * np.round(np.einsum("ij,ij->i", T, dv) / S)[:, None]
    )


# Largest clamped zone of the conformal scale, in lattice cells, that gets the deeper limit at a
# close pair of singularities: the zones at the analytic shapes' pairs are 16-23 cells; on the
# shared meshes zones of 50-340 cells (whole limbs) and of 36 (abc9, pikachu) raised the Chamfer
# distance by up to 2.3x when deepened (docs/BENCHMARKS.md, session 6).
_PAIR_ZONE_CELLS = 25.0


# The BLAS calls of the pipeline (SuperLU's kernels in the scale and relaxation solves, vector
# norms and dots in the conjugate gradients) are small: OpenBLAS's threads cost more in hand-offs
# than they gain, most on a busy machine (docs/BENCHMARKS.md, quad speed), so one thread.
@threadpool_limits.wrap(limits=1, user_api="blas")
def quad_mesh(
    V: np.ndarray,
    F: np.ndarray,
    u: np.ndarray,
    *,
    target_faces: int | None = None,
    edge_length: float | None = None,
    seed: int = 0,
    feature_angle: float = 45.0,
    smooth_iterations: int = 6,
    adaptive_scale: bool = True,
    parallel: bool = False,
    reduce_defects: bool = True,
    consistent: bool = True,
    relax_rounds: int = 3,
    chord_fit: float = 0.7,
    pair_clamp: float | None = 1.2,
    singular_axes: str | None = None,
    singular_pins: str | None = None,
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Pure-quad mesh of a triangle mesh aligned with a per-face cross field.

    Parameters
    ----------
    V : (n, 3) float
        Vertex positions.
    F : (f, 3) int
        Triangles, consistently oriented (the output follows their orientation).
    u : (f, 3) float
        Per-face representative of the 4-RoSy field ``{u, n x u, -u, -n x u}``; projected into
        the face plane and normalised here.
    target_faces : int, optional
        Approximate number of output quads (default: one per 8 input faces, at least 100).
    edge_length : float, optional
        Output edge length instead of ``target_faces``.
    seed : int
        Seed of the random initialisation and colouring; equal seeds give equal output.
    feature_angle : float
        Dihedral angle in degrees above which an edge is a sharp feature.
    smooth_iterations : int
        Local smoothing and reprojection passes (curve vertices slide along their curves).
    relax_rounds : int
        Sparse solves that then take the interior vertices to the harmonic equilibrium in their
        tangent planes (:func:`smooth.relax_tangential`); 0 keeps the local passes only.
    chord_fit : float
        Interior vertices move along their normals by this fraction of their quads' chord sag
        (:func:`smooth.chord_offset`), so that the quads straddle the input surface instead of
        cutting inside its convex parts: about a third of the Chamfer distance; 0 leaves every
        vertex on the input surface.
    adaptive_scale : bool
        Scale the lattice by the conformal factor that makes the field integrable
        (:mod:`crossgen.quad.scale`); fewer irregular vertices, less uniform quad sizes.
    pair_clamp : float, optional
        Lower limit of the conformal log-scale (instead of -0.6) in a clamped zone of at most
        25 lattice cells around two positive field singularities closer than one cell, so that
        each gets its own vertex more often (:func:`scale.conformal_scale`); None clamps them
        like the rest.
    singular_axes : {None, "all", "isolated"}
        Experimental, off by default: the consistency flow tracks the holonomy of these
        orientation-singular triangles per axis in their own frame (``"isolated"``: those with
        no other singular triangle within one uniform lattice cell), so that moving such a
        singularity costs ``consistency._AXIS_COST`` per unit beyond the first on each axis;
        by default a singular triangle is one node for both axes that passes flow through
        freely (:func:`consistency.consistent_offsets`). Not better on the analytic shapes
        over seeds 0-5 (docs/BENCHMARKS.md, session 7).
    singular_pins : {None, "isolated", "all"}
        The three vertices of each orientation-singular triangle of the refined mesh with no
        other within one uniform lattice cell (``"all"``: of every one) are pinned in the
        position field at the triangle's centroid (:func:`_singular_pins`), so that the field
        singularity sits on a lattice vertex: fewer clusters of irregular vertices next to
        singularities (blobs at 10k quads, seeds 0-11: 600 -> 515 singular vertices; two
        singularities closer than a cell cannot both sit on one, and ``"all"`` loses on the
        ellipsoid's pairs; docs/BENCHMARKS.md, session 8). None (the default) leaves the
        position field free there: ``"isolated"`` costs blobs' seed 0 its angle (3.39 -> 5.43
        degrees, over the 5-degree target) and organic meshes Chamfer distance, so it is opt-in.
    parallel : bool
        Update the vertices of each colour in parallel (numba ``prange``) on large levels; the
        same result as the serial sweep, faster only when cores are free.
    threads : int, optional
        1 or 2: with 2 a helper thread takes part of the position field's colour phases, of the
        surface projections and the conformal scale's factorisation (:mod:`crossgen.quad.threads`;
        the output is the same as with 1). None: 2 where the process may run on two or more
        CPUs and no other task is runnable on the second one when the call starts
        (:func:`crossgen.quad.threads.resolve`): on a busy machine the helper only waits.
    reduce_defects : bool
        Cancel adjacent irregular vertices and faces of the extracted mesh by local collapses,
        edge removals and splits (:mod:`crossgen.quad.topology`).
    consistent : bool
        Cancel the position-field dislocations before extraction
        (:mod:`crossgen.quad.consistency`): far fewer irregular vertices, about a second more.

    Returns
    -------
    QV : (m, 3) float64
        Quad mesh vertices.
    Q : (q, 4) int64
        Quads, oriented like the input faces.
    """
    V, F, u = _validate(V, F, u)
    if target_faces is not None and target_faces < 1:
        raise ValueError("target_faces must be positive")
    if edge_length is not None and not edge_length > 0:
        raise ValueError("edge_length must be positive")
    for name, value in (("singular_axes", singular_axes), ("singular_pins", singular_pins)):
        if value not in (None, "all", "isolated"):
            raise ValueError(f"{name} must be None, 'all' or 'isolated', got {value!r}")
    nthreads = threads_mod.resolve(threads)
    log.debug("quad_mesh on %d thread(s)", nthreads)
    rng = np.random.default_rng(seed)
    V, F, keep = prepare.weld(V, F)
    if len(F) == 0:
        raise ValueError("mesh has no non-degenerate faces")
    fn, fa = face_geometry(V, F)
    u = _tangent_field(V, F, u[keep], fn)
    area = float(fa.sum())
    if edge_length is not None:
        scale = 2.0 * float(edge_length)
    else:
        count = target_faces if target_faces is not None else max(len(F) // 8, 100)
        scale = 2.0 * np.sqrt(area / count)
    S = np.full(len(V), scale)
    table = None  # the welded input's edge table: the scale's and the refinement's first pass
    if adaptive_scale:
        phi, table = conformal_scale(
            V, F, u, pair_clamp=pair_clamp, pair_distance=scale,
            pair_area=_PAIR_ZONE_CELLS * scale**2, normals=fn, areas=fa, threads=nthreads,
            return_table=True,
        )  # fmt: skip
        va = np.bincount(F.ravel(), weights=np.repeat(fa / 3.0, 3), minlength=len(V))
        # same cell count as the uniform lattice: sum(area / S^2) = area / scale^2
        S = scale * np.exp(phi) * np.sqrt(np.sum(va * np.exp(-2.0 * phi)) / max(area, 1e-300))

    V, F, parent, S, (E, FE, ef, ecount) = prepare.refine_long_edges(
        V, F, 0.5 * S, vertex_data=S, return_edges=True, table=table
    )
    S = S[:, 0]
    u = u[parent]
    n = len(V)
    fn, fa = face_geometry(V, F)
    N = vertex_normals(V, F, normals=fn)
    N[np.linalg.norm(N, axis=1) < 0.5] = (0.0, 0.0, 1.0)  # cancelling normals: any plane
    Qv = prepare.face_field_to_vertices(V, F, N, u, areas=fa)
    feat = prepare.sharp_edges(V, F, E, ef, ecount, feature_angle, normals=fn)
    CO, CQ, corner = prepare.feature_constraints(V, n, feat)
    on_feature = np.zeros(n, dtype=bool)
    on_feature[feat.ravel()] = True
    boundary = np.zeros(n, dtype=bool)
    boundary[E[ecount == 1].ravel()] = True

    ptr, idx, w = hierarchy.csr_from_edges(E, n)
    phase_ptr, phase_idx = hierarchy.colour_phases(ptr, idx, rng)
    COw = _constraint_weight(Qv, N, CQ, on_feature)
    if singular_pins is not None:
        verts, targets = _singular_pins(V, F, E, FE, N, Qv, S, ptr, idx, scale, singular_pins)
        free = COw[verts] == 0.0  # feature constraints first
        CO[verts[free]], CQ[verts[free]], COw[verts[free]] = targets[free], 0.0, 1.0
    base = hierarchy.Level(
        V, N, prepare.vertex_areas(V, F, areas=fa), ptr, idx, w, phase_ptr, phase_idx,
        np.zeros((0, 2), np.int64), Qv, CO, CQ, COw, S,
    )  # fmt: skip
    levels, maps = hierarchy.build_hierarchy(base, rng)
    # the comb needs no origins: on the helper thread while this one solves the coarse levels
    if consistent:
        comb_job = threads_mod.submit(consistency.comb, ptr, idx, N, Qv, threads=nthreads)
    O = position.solve_positions(levels, maps, rng, parallel=parallel, threads=nthreads)

    if consistent:
        O = _consistent_origins(
            V, F, E, FE, N, comb_job.result(), O, S, COw, singular_axes, scale, nthreads
        )
    # the smoothing's projector needs only the refined mesh: built on the helper thread while
    # this one extracts and cleans up the quads
    projector_job = threads_mod.submit(
        smooth.SurfaceProjector, V, F, feat, 8, nthreads, threads=nthreads
    )
    P, PN, G, (pb, pf, pc) = extract.extract_graph(
        V, N, Qv, O, E, S, (boundary, on_feature, corner)
    )
    G = extract.prune_dangling(G, len(P))
    if len(G) == 0:
        raise ValueError("the mesh is too small for the requested quad size")
    face_ptr, face_idx = extract.manifold_faces(P, PN, G)
    G, removed = extract.remove_diagonals(P, face_ptr, face_idx, G)
    if removed:
        face_ptr, face_idx = extract.manifold_faces(P, PN, G)
    faces = [face_idx[a:b] for a, b in zip(face_ptr[:-1], face_ptr[1:], strict=True)]
    faces = cleanup.drop_hole_faces(faces, P, PN, pb)
    if reduce_defects:
        faces, P = topology.reduce_irregular(faces, P, pb | pf | pc)
    faces = cleanup.cut_large_polygons(faces, P)
    QV, Q, edge_ends, _ = cleanup.split_to_quads(faces, P)

    # feature vertices: flagged by their input vertices and close to a feature curve (a set that
    # merely touches a curve the field does not follow is left free)
    m = len(P)
    h = 0.5 * np.median(S)  # final edge length
    projector = projector_job.result()
    near_curve = np.linalg.norm(projector.to_curves(QV) - QV, axis=1) < 0.25 * h
    on_curve = np.zeros(len(QV), dtype=bool)
    on_curve[:m] = pf
    on_curve[m : m + len(edge_ends)] = pf[edge_ends[:, 0]] & pf[edge_ends[:, 1]]
    on_curve &= near_curve
    fixed = np.zeros(len(QV), dtype=bool)
    if pc.any():
        corners = V[corner]
        dist, near = cKDTree(corners).query(QV[:m])
        fixed[:m] = pc & (dist < 0.5 * h)
        QV[fixed] = corners[near[fixed[:m]]]
    shared = quad_edges(Q)  # the three steps below share them
    QV = smooth.smooth_and_project(
        QV, Q, projector, on_curve, fixed, smooth_iterations, edges=shared
    )
    QV = smooth.relax_tangential(QV, Q, projector, ~on_curve & ~fixed, relax_rounds, edges=shared)
    if chord_fit > 0.0:
        QV = smooth.chord_offset(QV, Q, projector, ~on_curve & ~fixed, chord_fit, edges=shared)
    used = np.unique(Q)
    remap = np.full(len(QV), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return QV[used], remap[Q]
