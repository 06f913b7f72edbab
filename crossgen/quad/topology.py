"""topology.py: greedy removal of irregular elements from the extracted polygon mesh.

After the pure-quad split every vertex of valence != 4 and every face of size != 4 of the
extracted (coarse) polygon mesh becomes a singular vertex. Position-field dislocations show up
as adjacent pairs of opposite defects (a triangle next to a valence-5 vertex, a valence-3 vertex
next to a pentagon, a valence-2 vertex). Five local operations cancel such pairs:

- edge collapse (the two ends merge at the midpoint; triangles on the edge vanish),
- edge removal (the two faces of an edge merge),
- edge rotation (an edge turned by one corner inside its two faces: the face sizes stay, one
  valence moves from each end to the new ends),
- face split (a diagonal cuts a polygon of six or more sides into a quad and the rest),
- vertex split (the inverse of an edge collapse: a vertex of valence 5 or more, or one next to a
  triangle, becomes two joined by a new edge; the new vertex reuses an index without faces).

The defect ``D = sum_v |valence_v - 4| + sum_f |size_f - 4|`` is the objective; rounds apply
the best non-overlapping operations with ``D`` decreasing, each only when the result stays a
closed, edge-manifold, consistently oriented polygon mesh with no folded or degenerate corner
(polygons of six or more sides may have reflex corners, not spikes);
then defect-neutral operations followed by a reducing one next to them. Vertex splits join in a
second phase (offered from the start they block better collapses). Last, a dislocation that
waits several cells from the defects it could cancel with is walked there: defect-neutral
operations that lower the capped sum of the distances between nearby defects, each followed by
the reducing and paired operations around it. Vertices on boundaries, feature curves and
corners are never touched.
"""

from __future__ import annotations

import numba
import numpy as np

_MIN_ANGLE = np.radians(5.0)
_MAX_ANGLE = np.radians(177.0)
_GLIDE_CAP = 8.0  # defects farther apart than this many edges do not attract each other
_GLIDE_RINGS = 6  # rings of faces around a move within which defects count
_GLIDE_GAIN = 0.25  # least fall of the attraction (in edges) for a defect-neutral move


class _Stars(dict):
    """Vertex -> the corners of its faces, each once, in the order ``for g in vf[v] for x in
    faces[g]`` first meets them (built when asked; the mesh drops a vertex's entry when a face
    at it changes). A set filled from these tuples equals, in iteration order too, one filled
    from the faces: the corners left out are repeats, and adding a member changes no set."""

    def __init__(self, vf: dict[int, set[int]], faces: dict[int, tuple[int, ...]]):
        super().__init__()
        self.vf, self.faces = vf, faces

    def __missing__(self, v: int) -> tuple[int, ...]:
        faces = self.faces
        star = self[v] = tuple(dict.fromkeys([x for g in self.vf.get(v, ()) for x in faces[g]]))
        return star


class _Mesh:
    """Polygon mesh with face and directed-edge tables (closed, manifold around free vertices)."""

    def __init__(self, faces: list[np.ndarray], P: np.ndarray, protected: list[bool] | None = None):
        self.P = P
        self.protected = protected if protected is not None else [False] * len(P)
        self.split_vertices = False  # offer vertex splits (the second phase)
        self.faces: dict[int, tuple[int, ...]] = {}
        self.vf: dict[int, set[int]] = {}
        self.he: dict[tuple[int, int], int] = {}
        self.next_id = 0
        self.free: set[int] = set()
        self.centroids: dict[int, np.ndarray] = {}  # face id -> centroid (see centroid)
        self.guarded: dict[int, bool] = {}  # face id -> a protected vertex among its corners
        self.rings: dict[int, list[tuple[int, ...]] | None] = {}  # vertex -> _ring, as built
        self.stars = _Stars(self.vf, self.faces)
        for f in faces:
            self.add(tuple(int(x) for x in f))
        # indices without faces (unused lattice points, collapsed vertices): a vertex split
        # takes its new vertex from here, so the vertex array never grows
        self.free = set(range(len(P))).difference(self.vf)

    def add(self, f: tuple[int, ...]) -> int:
        fid = self.next_id
        self.next_id += 1
        self.faces[fid] = f
        self.guarded[fid] = True in map(self.protected.__getitem__, f)
        self._forget(f)
        vf, he, n = self.vf, self.he, len(f)
        for k, a in enumerate(f):
            vf.setdefault(a, set()).add(fid)
            he[(a, f[(k + 1) % n])] = fid
        self.free.difference_update(f)
        return fid

    def _forget(self, f: tuple[int, ...]) -> None:
        """Drop the cached rings and stars of the corners of a face that comes or goes."""
        rings, stars = self.rings, self.stars
        if rings or stars:
            for a in f:
                rings.pop(a, None)
                stars.pop(a, None)

    def remove(self, fid: int) -> None:
        f = self.faces.pop(fid)
        self.centroids.pop(fid, None)
        del self.guarded[fid]
        self._forget(f)
        for k, a in enumerate(f):
            self.vf[a].discard(fid)
            self.he.pop((a, f[(k + 1) % len(f)]), None)
            if not self.vf[a]:
                self.free.add(a)

    def move(self, v: int, p) -> None:
        """Set ``P[v]``; the centroids of the faces at ``v`` are forgotten."""
        self.P[v] = p
        for fid in self.vf.get(v, ()):
            self.centroids.pop(fid, None)

    def centroid(self, fid: int) -> np.ndarray:
        """``(3,)`` mean of the corners of face ``fid`` (:func:`_mean`), computed once per face
        and position of its corners."""
        c = self.centroids.get(fid)
        if c is None:
            c = self.centroids[fid] = _mean(self.P, list(self.faces[fid]))
        return c

    def neighbours(self, v: int, faces: list[tuple[int, ...]]) -> set[int]:
        out = set()
        for f in faces:
            k = f.index(v)
            out.add(f[k - 1])
            out.add(f[(k + 1) % len(f)])
        return out


@numba.njit(cache=True)
def _corner_ok(pts: np.ndarray, reflex: bool = False) -> bool:
    """Every corner of the polygon ``(k, 3)`` turns the same way as the polygon and has an angle
    between 5 and 177 degrees; with ``reflex``, a corner may also turn the other way (a reflex
    corner, an angle of 183 to 355 degrees), but still no spike or straight corner."""
    k = len(pts)
    normal = np.zeros(3)
    for i in range(k):
        normal += np.cross(pts[i], pts[(i + 1) % k])
    length = np.sqrt(normal @ normal)
    if length < 1e-30:
        return False
    normal /= length
    lo, hi = np.cos(_MIN_ANGLE), np.cos(_MAX_ANGLE)
    for i in range(k):
        a = pts[i - 1] - pts[i]
        b = pts[(i + 1) % k] - pts[i]
        la, lb = np.sqrt(a @ a), np.sqrt(b @ b)
        if la < 1e-30 or lb < 1e-30:
            return False
        if not reflex and np.cross(b, a) @ normal <= 0.0:
            return False
        c = (a @ b) / (la * lb)
        if not hi < c < lo:
            return False
    return True


# faces of this many sides may have reflex corners: the large polygons of the extraction (holes
# where the lattice is coarse, near negative singularities) are seldom convex, so with the strict
# test no operation could touch them and the valence-2 vertices on them stayed
_LARGE_POLYGON = 6


def _defect_change(mesh: _Mesh, removed: list[int], added: list[tuple[int, ...]],
                   gone: set[int]) -> int | None:  # fmt: skip
    """Change of the defect when faces ``removed`` are replaced by ``added`` (vertices ``gone``
    disappear); ``None`` when a new face is degenerate or a vertex is left with under three
    faces (the cheap part of the test of an operation)."""
    faces, vf = mesh.faces, mesh.vf
    delta = 0  # an integer sum (exact, so the order of terms is free)
    count: dict[int, int] = {}
    get = count.get
    for fid in removed:
        f = faces[fid]
        delta -= abs(len(f) - 4)
        for v in f:
            count[v] = get(v, 0) - 1
    for f in added:
        n = len(f)
        if n < 3 or len(set(f)) != n:
            return None
        delta += abs(n - 4)
        for v in f:
            count[v] = get(v, 0) + 1
    for v, c in count.items():
        before = len(vf.get(v, ()))  # closed and edge-manifold: as many faces as edges
        if before == 0:  # a new vertex (vertex split)
            if c < 3:
                return None
            delta += abs(c - 4)
            continue
        if v in gone:
            delta -= abs(before - 4)
            continue
        after = before + c
        if after < 3:
            return None
        if c:
            delta += abs(after - 4) - abs(before - 4)
    return delta


def _is_valid(mesh: _Mesh, removed: list[int], added: list[tuple[int, ...]],
              pos: dict[int, np.ndarray]) -> bool:  # fmt: skip
    """Whether replacing faces ``removed`` by ``added`` (``pos`` moves vertices) leaves a closed,
    edge-manifold, consistently oriented mesh without folded or degenerate corners."""
    faces, he = mesh.faces, mesh.he
    removed_set = set(removed)
    # directed edges: new ones must not exist elsewhere, and every edge must keep its reverse
    new_he: set[tuple[int, int]] = set()
    for f in added:
        n = len(f)
        for k in range(n):
            e = (f[k], f[(k + 1) % n])
            if e in new_he:
                return False
            owner = he.get(e)
            if owner is not None and owner not in removed_set:
                return False
            new_he.add(e)
    for a, b in new_he:
        if (b, a) not in new_he:
            owner = he.get((b, a))
            if owner is None or owner in removed_set:
                return False
    # an old edge whose partner face is replaced must come back in the new faces
    for fid in removed:
        f = faces[fid]
        n = len(f)
        for k in range(n):
            a, b = f[k], f[(k + 1) % n]
            owner = he.get((b, a))
            if owner is not None and owner not in removed_set and (a, b) not in new_he:
                return False
    P = mesh.P
    for f in added:
        if pos and not pos.keys().isdisjoint(f):
            pts = np.array([pos[x] if x in pos else P[x] for x in f])
        else:
            pts = P[list(f)]
        if not _corner_ok(pts, len(f) >= _LARGE_POLYGON):
            return False
    return True


def _collapse(mesh: _Mesh, a: int, b: int, diagonal_of: int = -1):
    """Faces replaced when ``b`` merges into ``a`` at the midpoint (``a, b`` an edge, or the
    opposite corners of quad ``diagonal_of``, which then vanishes)."""
    faces = mesh.faces
    removed = sorted(mesh.vf[a] | mesh.vf[b])
    added = []
    for fid in removed:
        if fid == diagonal_of:
            continue
        f = faces[fid]
        if b not in f:
            added.append(f)  # only ``a``: unchanged
        elif a in f:
            n = len(f)
            ka, kb = f.index(a), f.index(b)
            if (ka - kb) % n not in (1, n - 1):
                return None  # the face would be pinched
            if n > 3:  # a triangle on the edge vanishes
                added.append(f[:kb] + f[kb + 1 :])
        else:
            added.append(tuple([a if x == b else x for x in f]))
    return removed, added, {b}, {a: 0.5 * (mesh.P[a] + mesh.P[b])}


def _remove_edge(mesh: _Mesh, a: int, b: int):
    """The two faces of edge ``a b`` merged into one."""
    f0, f1 = mesh.he.get((a, b)), mesh.he.get((b, a))
    if f0 is None or f1 is None or f0 == f1:
        return None
    p, q = list(mesh.faces[f0]), list(mesh.faces[f1])
    if len(set(p) & set(q)) != 2:
        return None
    k = p.index(b)  # p = (.., a, b, ..): walk p from b to a, then q from a to b
    p = p[k:] + p[:k]
    m = q.index(a)
    q = q[m:] + q[:m]  # q = (a, .., b)
    merged = tuple(p[:-1] + q[:-1]) if p[-1] == a and q[-1] == b else None
    if merged is None:
        return None
    return [f0, f1], [merged], set(), {}


def _rotate_edge(mesh: _Mesh, a: int, b: int, step: int):
    """Edge ``a b`` turned by ``step`` (+-1) corners inside the union of its two faces; the face
    sizes stay, the valences move (``a``, ``b`` lose one, the new ends gain one)."""
    built = _remove_edge(mesh, a, b)
    if built is None:
        return None
    removed, (merged,), _, _ = built
    n = len(merged)
    size = len(mesh.faces[removed[0]])  # merged = (b, .., a, ..): a at index size - 1
    i, j = step % n, (size - 1 + step) % n
    r = merged[i:] + merged[:i]  # starts at the new end i; the other end at j - i
    k = (j - i) % n
    return removed, [tuple(r[: k + 1]), tuple([*r[k:], r[0]])], set(), {}


def _ring(mesh: _Mesh, v: int) -> list[tuple[int, ...]] | None:
    """Faces around ``v`` in order, each rotated to start at ``v``: ``(v, n_{i+1}, .., n_i)``,
    so that face ``i + 1`` starts with the edge ``v n_{i+1}`` (``None`` if not a closed fan).
    Kept until a face at ``v`` changes (``_Mesh.rings``); not to be modified."""
    rings = mesh.rings
    if v in rings:
        return rings[v]
    ring = rings[v] = _fan(mesh, v)
    return ring


def _fan(mesh: _Mesh, v: int) -> list[tuple[int, ...]] | None:
    """:func:`_ring`, built from the faces at ``v``."""
    fids = mesh.vf.get(v)
    if not fids:
        return None
    by_last = {}
    for fid in fids:
        f = mesh.faces[fid]
        k = f.index(v)
        r = f[k:] + f[:k]
        by_last[r[-1]] = r
    if len(by_last) != len(fids):
        return None
    r = mesh.faces[min(fids)]
    k = r.index(v)
    ring = [r[k:] + r[:k]]
    while len(ring) < len(fids):
        nxt = by_last.get(ring[-1][1])
        if nxt is None:
            return None
        ring.append(nxt)
    return ring if by_last.get(ring[-1][1]) == ring[0] else None


def _spare(mesh: _Mesh) -> int | None:
    """The least free index that is not protected (``None`` if there is none)."""
    free = mesh.free
    if not free:
        return None
    w = min(free)  # usually not protected: no need to filter the whole set
    if not mesh.protected[w]:
        return w
    spare = [x for x in free if not mesh.protected[x]]
    return min(spare) if spare else None


def _mean(P: np.ndarray, rows: list[int]) -> np.ndarray:
    """``P[rows].mean(axis=0)`` with the same arithmetic (sum along the rows, then one
    division by their count) and without the overhead of ``np.mean``."""
    return P[rows].sum(axis=0) / len(rows)


def _split_vertex(mesh: _Mesh, v: int, i: int, j: int, pull: float = 0.35):
    """Inverse of an edge collapse: ``v`` splits into ``v`` and a free vertex ``w`` joined by a
    new edge that runs through faces ``i`` and ``j`` of its ring (each gains a side); ``w``
    takes the edges between them. A valence-5 vertex between two triangles becomes a quad
    fan with one valence-3 vertex."""
    ring = _ring(mesh, v)
    if ring is None or not 2 <= j - i <= len(ring) - 2:
        return None
    w = _spare(mesh)
    if w is None:
        return None
    fids = [mesh.he[(f[0], f[1])] for f in ring]
    added = []
    for k, f in enumerate(ring):
        if k == i:
            added.append((v, w, *f[1:]))  # (v, n_{i+1}, ..) -> (v, w, n_{i+1}, ..)
        elif k == j:
            added.append((*f, w))  # (v, n_{j+1}, .., n_j) -> (v, .., n_j, w)
        elif i < k < j:
            added.append((w, *f[1:]))
        else:
            added.append(f)
    P = mesh.P
    moved = _mean(P, [f[1] for f in ring[i:j]])  # n_{i+1} .. n_j
    kept = _mean(P, [f[1] for f in ring[j:] + ring[:i]])
    p = P[v]
    return fids, added, set(), {v: p + pull * (kept - p), w: p + pull * (moved - p)}


def _split_face(mesh: _Mesh, fid: int, k: int):
    """Polygon ``fid`` cut by the diagonal from its corner ``k`` to corner ``k + 3``."""
    f = mesh.faces[fid]
    n = len(f)
    r = [f[(k + i) % n] for i in range(n)]
    return [fid], [tuple(r[:4]), tuple([r[3], *r[4:], r[0]])], set(), {}


def _candidates(mesh: _Mesh, protected: list[bool], verts: set[int] | None = None):
    """Operations around irregular vertices and faces (all, or those near ``verts``)."""
    if verts is None:
        fids = list(mesh.faces)
        vids = list(mesh.vf)
    else:
        fids = sorted({g for v in verts for g in mesh.vf.get(v, ())})
        vids = sorted({x for g in fids for x in mesh.faces[g]})
    out = []
    edges = set()
    faces, vf = mesh.faces, mesh.vf
    for fid in fids:
        f = faces[fid]
        n = len(f)
        if n != 4:
            for k in range(n):
                edges.add((min(f[k], f[(k + 1) % n]), max(f[k], f[(k + 1) % n])))
            if n >= 6:
                out.extend(("split", fid, k) for k in range(n))
        elif len(vf[f[0]]) != 4 or len(vf[f[1]]) != 4 or len(vf[f[2]]) != 4 or len(vf[f[3]]) != 4:
            out.append(("diagonal", fid, 0))
            out.append(("diagonal", fid, 1))
    for v in vids:
        fs = vf[v]
        if len(fs) and len(fs) != 4:
            for w in mesh.neighbours(v, [faces[g] for g in fs]):
                edges.add((min(v, w), max(v, w)))
    if mesh.split_vertices:  # valence 5+, or 4+ next to a triangle: split into two
        for v in vids:
            fs = vf[v]
            k = len(fs)
            if protected[v] or k < 4:
                continue
            if k > 4 or min([len(faces[g]) for g in fs]) < 4:
                out.extend(
                    ("vsplit", v, i, j) for i in range(k) for j in range(i + 2, k - 1 + (i > 0))
                )
    for a, b in sorted(edges):
        if protected[a] or protected[b]:
            continue
        out.append(("collapse", a, b))
        out.append(("remove", a, b))
        out.append(("rotate", a, b, 1))
        out.append(("rotate", a, b, -1))
    return out


def _quick_delta(mesh: _Mesh, op) -> int | float | None:
    """The defect change of ``op`` from valences and face sizes alone, without building it:
    ``None`` when it cannot be built or replaces a face with a protected corner, else the
    change :func:`_defect_change` gives whenever it gives one (``-inf``: not worked out here).
    An operation whose quick change exceeds a limit is turned down as it would be built."""
    kind = op[0]
    if kind == "collapse":
        return _collapse_delta(mesh, op[1], op[2], -1)
    if kind == "remove" or kind == "rotate":
        return _edge_delta(mesh, op[1], op[2], op[3] if kind == "rotate" else 0)
    if kind == "diagonal":
        f = mesh.faces.get(op[1])
        if f is None or len(f) != 4:
            return None
        return _collapse_delta(mesh, f[op[2]], f[op[2] + 2], op[1])
    if kind == "vsplit":
        return _split_vertex_delta(mesh, op[1], op[2], op[3])
    return _split_face_delta(mesh, op[1], op[2])


def _change(valence: int, by: int) -> int:
    """Change of ``|valence - 4|`` when the valence changes by ``by``."""
    return abs(valence + by - 4) - abs(valence - 4)


def _collapse_delta(mesh: _Mesh, a: int, b: int, diagonal_of: int) -> int | None:
    """:func:`_quick_delta` of :func:`_collapse`: ``b`` goes, ``a`` takes its faces, the faces
    on both lose ``b`` (triangles vanish, and so does quad ``diagonal_of``)."""
    vf, faces, guarded = mesh.vf, mesh.faces, mesh.guarded
    A, B = vf.get(a), vf.get(b)
    if not A or not B:
        return None
    for g in A:
        if guarded[g]:
            return None
    for g in B:
        if guarded[g]:
            return None
    both = A & B
    delta = -abs(len(B) - 4)  # b disappears
    lost: dict[int, int] = {}  # other vertices that lose a face: the third corners of triangles
    kept = 0  # faces on both that stay (with one side fewer)
    for g in both:
        f = faces[g]
        n = len(f)
        if g == diagonal_of:  # the quad vanishes, its two other corners lose it
            for x in f:
                if x != a and x != b:
                    lost[x] = lost.get(x, 0) + 1
            continue
        if n > 3:
            kept += 1
            delta += abs(n - 5) - abs(n - 4)
        else:
            delta -= 1
            for x in f:
                if x != a and x != b:
                    lost[x] = lost.get(x, 0) + 1
    by = len(B) - 2 * len(both) + kept
    if by:
        delta += _change(len(A), by)
    for x, k in lost.items():
        delta += _change(len(vf[x]), -k)
    return delta


def _edge_delta(mesh: _Mesh, a: int, b: int, step: int) -> int | None:
    """:func:`_quick_delta` of :func:`_remove_edge` (``step`` 0) and :func:`_rotate_edge`."""
    he = mesh.he
    f0, f1 = he.get((a, b)), he.get((b, a))
    if f0 is None or f1 is None or f0 == f1:
        return None
    guarded = mesh.guarded
    if guarded[f0] or guarded[f1]:
        return None
    vf, faces = mesh.vf, mesh.faces
    p, q = faces[f0], faces[f1]
    delta = _change(len(vf[a]), -1) + _change(len(vf[b]), -1)  # both end inside one face
    if step == 0:  # one face of len(p) + len(q) - 2 sides
        return delta + abs(len(p) + len(q) - 6) - abs(len(p) - 4) - abs(len(q) - 4)
    # the sizes stay; the new edge joins the corners after b in p and after a in q (step 1) or
    # those before a in p and before b in q (step -1)
    if step == 1:
        c, d = p[(p.index(b) + 1) % len(p)], q[(q.index(a) + 1) % len(q)]
    else:
        c, d = p[p.index(a) - 1], q[q.index(b) - 1]
    return delta + _change(len(vf[c]), 1) + _change(len(vf[d]), 1)


def _split_vertex_delta(mesh: _Mesh, v: int, i: int, j: int) -> int | None:
    """:func:`_quick_delta` of :func:`_split_vertex`: ``v`` keeps the faces outside ``i+1 ..
    j-1`` of its ring, the new vertex gets faces ``i .. j``, which two gain a side."""
    fids = mesh.vf.get(v)
    if not fids:
        return None
    guarded = mesh.guarded
    for g in fids:
        if guarded[g]:
            return None
    ring = _ring(mesh, v)
    if ring is None or not 2 <= j - i <= len(ring) - 2:
        return None
    k = len(ring)
    if j >= k:  # a stale candidate (the ring lost faces): built as it comes
        return -np.inf
    si, sj = len(ring[i]), len(ring[j])
    return (_change(k, i + 1 - j) + abs(j - i - 3) + abs(si - 3) - abs(si - 4)
            + abs(sj - 3) - abs(sj - 4))  # fmt: skip


def _split_face_delta(mesh: _Mesh, fid: int, k: int) -> int | float | None:
    """:func:`_quick_delta` of :func:`_split_face`: a quad and a polygon of two sides fewer,
    corners ``k`` and ``k + 3`` gain a face."""
    f = mesh.faces.get(fid)
    if f is None or k >= len(f) or mesh.guarded[fid]:
        return None
    n = len(f)
    if n < 6:
        return -np.inf
    vf = mesh.vf
    return (abs(n - 6) - abs(n - 4) + _change(len(vf[f[k]]), 1)
            + _change(len(vf[f[(k + 3) % n]]), 1))  # fmt: skip


def _try(mesh: _Mesh, op, protected: list[bool], limit: float = np.inf):
    """``(defect change, built operation)`` of a valid operation changing the defect by at most
    ``limit``, else ``None``. With the mesh's own flags, :func:`_quick_delta` first turns down
    the operations that touch a protected vertex or change the defect by more than ``limit``
    without building them."""
    if protected is mesh.protected:
        quick = _quick_delta(mesh, op)
        if quick is None or quick > limit:
            return None
    built = _build(mesh, op)
    if built is None:
        return None
    removed, added, gone, pos = built
    faces = mesh.faces
    for fid in removed:
        for v in faces[fid]:
            if protected[v]:
                return None
    delta = _defect_change(mesh, removed, added, gone)
    if delta is None or delta > limit or not _is_valid(mesh, removed, added, pos):
        return None
    return float(delta), built


def _apply(mesh: _Mesh, built):
    """Apply a built operation; returns what :func:`_undo` needs."""
    removed, added, _, pos = built
    old_faces = [mesh.faces[fid] for fid in removed]
    old_pos = {v: mesh.P[v].copy() for v in pos}
    for fid in removed:
        mesh.remove(fid)
    new_ids = [mesh.add(f) for f in added]
    for v, p in pos.items():
        mesh.move(v, p)
    return new_ids, old_faces, old_pos


def _undo(mesh: _Mesh, record) -> None:
    new_ids, old_faces, old_pos = record
    for fid in new_ids:
        mesh.remove(fid)
    for f in old_faces:
        mesh.add(f)
    for v, p in old_pos.items():
        mesh.move(v, p)


def _irregular_count(mesh: _Mesh, verts: set[int]) -> int:
    """Irregular vertices in ``verts`` plus non-quad faces around them."""
    around = {g for v in verts for g in mesh.vf.get(v, ())}
    count = sum(len(mesh.vf.get(v, ())) not in (0, 4) for v in verts)
    return count + sum(len(mesh.faces[g]) != 4 for g in around)


def _pair_moves(mesh: _Mesh, protected: list[bool], verts: set[int] | None) -> set[int]:
    """Defect-neutral operations near ``verts`` kept only when they enable a defect-reducing one
    next to them (two defects one step apart are brought together and cancelled); returns the
    vertices of the new faces."""
    neutral = []
    for op in _candidates(mesh, protected, verts):
        t = _try(mesh, op, protected, limit=0)
        if t is not None and t[0] == 0:
            neutral.append(op)
    changed: set[int] = set()
    for op in neutral:
        t = _try(mesh, op, protected, limit=0)
        if t is None or t[0] != 0:
            continue
        # a moved defect needs another one around to cancel with (two irregular elements
        # suffice: a valence-2 vertex beside a valence-5 one can end as one valence-3 vertex)
        near = _grow(mesh, {v for fid in t[1][0] for v in mesh.faces[fid]})
        if _irregular_count(mesh, near) < 2:
            continue
        record = _apply(mesh, t[1])
        region = {x for fid in record[0] for x in mesh.faces[fid]}
        best = None
        options = _candidates(mesh, protected, region) if _irregular_count(mesh, region) > 1 else []
        for op2 in options:
            t2 = _try(mesh, op2, protected, limit=-1)
            if t2 is not None and t2[0] < 0 and (best is None or t2[0] < best[0]):
                best = t2
        if best is None:
            _undo(mesh, record)
        else:
            second = _apply(mesh, best[1])
            changed.update(x for fid in record[0] + second[0] if fid in mesh.faces
                           for x in mesh.faces[fid])  # fmt: skip
    return changed


def _build(mesh: _Mesh, op):
    kind = op[0]
    if kind == "vsplit":
        return _split_vertex(mesh, op[1], op[2], op[3])
    if kind == "split":
        if op[1] not in mesh.faces or op[2] >= len(mesh.faces[op[1]]):
            return None
        return _split_face(mesh, op[1], op[2])
    if kind == "diagonal":
        f = mesh.faces.get(op[1])
        if f is None or len(f) != 4:
            return None
        return _collapse(mesh, f[op[2]], f[op[2] + 2], diagonal_of=op[1])
    a, b = op[1], op[2]
    if (a, b) not in mesh.he and (b, a) not in mesh.he:
        return None
    if kind == "rotate":
        return _rotate_edge(mesh, a, b, op[3])
    return _collapse(mesh, a, b) if kind == "collapse" else _remove_edge(mesh, a, b)


def _grow(mesh: _Mesh, verts: set[int] | None) -> set[int] | None:
    """``verts`` and the vertices of their faces (``None`` stays everything)."""
    if verts is None:
        return None
    stars = mesh.stars
    return {x for v in verts for x in stars[v]}


def _defect_points(mesh: _Mesh, verts: set[int]) -> np.ndarray:
    """Positions of the irregular vertices in ``verts`` and the centroids of the non-quad
    faces among their faces, ``(k, 3)``."""
    vf, faces = mesh.vf, mesh.faces
    rows = [v for v in verts if len(vf.get(v, ())) not in (0, 4)]
    around = {g for v in verts for g in vf.get(v, ())}  # the order of the old loop over it
    centres = [mesh.centroid(g) for g in around if len(faces[g]) != 4]
    if not centres:
        return mesh.P[rows]
    return np.concatenate((mesh.P[rows], np.array(centres)))


def _attraction(pts: np.ndarray, cap: float) -> float:
    """Sum over pairs of defects of their distance, capped: lower when defects gather."""
    if len(pts) < 2:
        return 0.0
    return float(_capped_distances(pts, cap).sum()) * 0.5


@numba.njit(cache=True)
def _capped_distances(pts: np.ndarray, cap: float) -> np.ndarray:
    """``(k, k)`` distances between the rows of ``pts (k, 3)``, at most ``cap``: numpy's
    ``np.minimum(np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(axis=2)), cap)`` bit for bit
    for finite points (squares summed in axis order; a negated difference has the same square,
    so each pair is worked out once; no temporaries of ``(k, k, 3)``)."""
    k = len(pts)
    out = np.zeros((k, k))
    for i in range(k):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        for j in range(i + 1, k):
            dx, dy, dz = x - pts[j, 0], y - pts[j, 1], z - pts[j, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            out[i, j] = out[j, i] = d if d < cap else cap
    return out


def _glide(mesh: _Mesh, protected: list[bool], h: float, rounds: int) -> None:
    """Defect-neutral operations that bring nearby defects together (the sum of the pairwise
    distances of the defects within ``_GLIDE_RINGS`` rings, each capped at ``_GLIDE_CAP`` edges,
    falls by at least ``_GLIDE_GAIN`` edges), each followed by greedy rounds and pair moves
    there: a dislocation walks to the defects it can cancel with, several cells away. Later
    rounds look only near what the last one changed."""
    cap = _GLIDE_CAP * h
    near: set[int] | None = None  # where the last round changed the defects (None: anywhere)
    for _ in range(rounds):
        clustered = set()
        for v in mesh.vf if near is None else near:
            fs = mesh.vf.get(v, ())
            if fs and (len(fs) != 4 or any(len(mesh.faces[g]) != 4 for g in fs)):
                clustered.add(v)
        if not clustered:
            return
        scored = []
        hoods: dict[frozenset, tuple[set[int], float]] = {}  # ops on one edge share faces
        for op in _candidates(mesh, protected, clustered):
            t = _try(mesh, op, protected, limit=0)
            if t is None or t[0] != 0:
                continue
            key = frozenset(t[1][0])
            if key not in hoods:
                hood = {v for fid in key for v in mesh.faces[fid]}
                for _ in range(_GLIDE_RINGS):
                    hood = _grow(mesh, hood)
                hoods[key] = hood, _attraction(_defect_points(mesh, hood), cap)
            hood, before = hoods[key]
            record = _apply(mesh, t[1])
            after = _attraction(_defect_points(mesh, hood | set(t[1][3])), cap)
            _undo(mesh, record)
            if after < before - _GLIDE_GAIN * h:
                scored.append((after - before, len(scored), op))
        changed = _apply_best(mesh, protected, scored, neutral=True)
        if not changed:
            return
        dirty = near = changed
        for _ in range(4):
            dirty = _greedy_round(mesh, protected, _grow(mesh, dirty))
            near |= dirty
            if not dirty:
                break
        near |= _pair_moves(mesh, protected, changed)
        for _ in range(_GLIDE_RINGS):  # the defects the moved ones attract
            near = _grow(mesh, near)


def _greedy_round(mesh: _Mesh, protected: list[bool], verts: set[int] | None) -> set[int]:
    """Apply the defect-reducing operations near ``verts`` (all when ``None``), best first and
    non-overlapping; returns the vertices of the new faces."""
    scored = []
    for op in _candidates(mesh, protected, verts):
        t = _try(mesh, op, protected, limit=-1)
        if t is not None and t[0] < 0:
            scored.append((t[0], len(scored), op))
    return _apply_best(mesh, protected, scored, neutral=False)


def _apply_best(mesh: _Mesh, protected: list[bool], scored: list, neutral: bool) -> set[int]:
    """Apply the operations of ``scored`` (``(score, order, op)``) best first where, tried again,
    each still changes the defect count as wanted (by 0 with ``neutral``, else down) and its
    region touches no earlier one's: the vertices of the faces it replaces, grown by one ring
    with ``neutral``. Returns the vertices of the new faces."""
    scored.sort()
    busy: set[int] = set()
    changed: set[int] = set()
    for _, _, op in scored:
        t = _try(mesh, op, protected, limit=0 if neutral else -1)
        if t is None or (t[0] != 0 if neutral else t[0] >= 0):
            continue
        region = {v for fid in t[1][0] for v in mesh.faces[fid]}
        if neutral:
            region = _grow(mesh, region)
        if region & busy:
            continue
        busy |= region
        record = _apply(mesh, t[1])
        changed.update(x for fid in record[0] for x in mesh.faces[fid])
    return changed


def reduce_irregular(
    faces: list[np.ndarray],
    P: np.ndarray,
    protected: np.ndarray,
    max_rounds: int = 12,
    pairs: bool = True,
    pair_rounds: int = 3,
    split_vertices: bool = True,
    glide_rounds: int = 8,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Cancel adjacent defects of a closed polygon mesh by local operations.

    Parameters
    ----------
    faces : list of (k,) int64
        Polygons over ``P``, consistently oriented.
    P : (m, 3) float64
        Vertex positions (a collapsed pair moves to its midpoint; the other vertex is unused).
    protected : (m,) bool
        Vertices no operation may touch (boundary, feature, corner vertices and their faces).
    max_rounds : int
        Rounds of non-overlapping operations.
    pairs : bool
        When no single operation helps, also try defect-neutral operations followed by a
        defect-reducing one next to them.
    pair_rounds : int
        How many times (with ``pairs``).
    split_vertices : bool
        A second phase of the same rounds with vertex splits offered too (the new vertex takes
        an index of ``P`` without faces, so ``P`` keeps its length; a split vertex moves).
    glide_rounds : int
        Rounds of defect-neutral moves that bring nearby defects together (0: none).

    Returns
    -------
    faces : list of (k,) int64
    P : (m, 3) float64
        Same length as the input.
    """
    P = np.array(P, dtype=np.float64)
    protected = np.asarray(protected, dtype=bool)
    if protected.shape != (len(P),):
        raise ValueError("protected must be one flag per vertex")
    protected = protected.tolist()  # plain bools: indexing a list is much cheaper per lookup
    mesh = _Mesh(faces, P, protected)
    _rounds(mesh, protected, max_rounds, pair_rounds if pairs else 0)
    if split_vertices:
        mesh.split_vertices = True
        _rounds(mesh, protected, max_rounds, pair_rounds if pairs else 0)
    if glide_rounds:
        E = np.array([(f[k - 1], f[k]) for f in mesh.faces.values() for k in range(len(f))])
        h = float(np.median(np.linalg.norm(P[E[:, 0]] - P[E[:, 1]], axis=1)))
        _glide(mesh, protected, h, glide_rounds)
    return [np.array(f, dtype=np.int64) for f in mesh.faces.values()], P


def _rounds(mesh: _Mesh, protected: list[bool], max_rounds: int, pair_rounds: int) -> None:
    """Greedy rounds until nothing helps, then up to ``pair_rounds`` rounds of pair moves."""
    dirty: set[int] | None = None  # where operations may have become possible; None: anywhere
    since_pairs: set[int] | None = None
    for _ in range(max_rounds):
        changed = _greedy_round(mesh, protected, _grow(mesh, dirty))
        if changed:
            dirty = changed
            if since_pairs is not None:
                since_pairs |= changed
            continue
        if pair_rounds == 0:
            break
        changed = _pair_moves(mesh, protected, _grow(mesh, since_pairs))
        if not changed:
            break
        dirty, since_pairs = changed, set(changed)
        pair_rounds -= 1
