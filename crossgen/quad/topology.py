"""topology.py: greedy removal of irregular elements from the extracted polygon mesh.

After the pure-quad split every vertex of valence != 4 and every face of size != 4 of the
extracted (coarse) polygon mesh becomes a singular vertex. Position-field dislocations show up
as adjacent pairs of opposite defects (a triangle next to a valence-5 vertex, a valence-3 vertex
next to a pentagon, a valence-2 vertex). Four local operations cancel such pairs:

- edge collapse (the two ends merge at the midpoint; triangles on the edge vanish),
- edge removal (the two faces of an edge merge),
- edge rotation (an edge turned by one corner inside its two faces: the face sizes stay, one
  valence moves from each end to the new ends),
- face split (a diagonal cuts a polygon of six or more sides into a quad and the rest).

The defect ``D = sum_v |valence_v - 4| + sum_f |size_f - 4|`` is the objective; rounds apply
the best non-overlapping operations with ``D`` decreasing, each only when the result stays a
closed, edge-manifold, consistently oriented polygon mesh with no folded or degenerate corner.
Vertices on boundaries, feature curves and corners are never touched.
"""

from __future__ import annotations

import numba
import numpy as np

_MIN_ANGLE = np.radians(5.0)
_MAX_ANGLE = np.radians(177.0)


class _Mesh:
    """Polygon mesh with face and directed-edge tables (closed, manifold around free vertices)."""

    def __init__(self, faces: list[np.ndarray], P: np.ndarray):
        self.P = P
        self.faces: dict[int, tuple[int, ...]] = {}
        self.vf: dict[int, set[int]] = {}
        self.he: dict[tuple[int, int], int] = {}
        self.next_id = 0
        for f in faces:
            self.add(tuple(int(x) for x in f))

    def add(self, f: tuple[int, ...]) -> int:
        fid = self.next_id
        self.next_id += 1
        self.faces[fid] = f
        for k, a in enumerate(f):
            self.vf.setdefault(a, set()).add(fid)
            self.he[(a, f[(k + 1) % len(f)])] = fid
        return fid

    def remove(self, fid: int) -> None:
        f = self.faces.pop(fid)
        for k, a in enumerate(f):
            self.vf[a].discard(fid)
            self.he.pop((a, f[(k + 1) % len(f)]), None)

    def neighbours(self, v: int, faces: list[tuple[int, ...]]) -> set[int]:
        out = set()
        for f in faces:
            k = f.index(v)
            out.add(f[k - 1])
            out.add(f[(k + 1) % len(f)])
        return out


@numba.njit(cache=True)
def _corner_ok(pts: np.ndarray) -> bool:
    """Every corner of the polygon ``(k, 3)`` turns the same way as the polygon and has an angle
    between 5 and 177 degrees."""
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
        if np.cross(b, a) @ normal <= 0.0:
            return False
        c = (a @ b) / (la * lb)
        if not hi < c < lo:
            return False
    return True


def _evaluate(mesh: _Mesh, removed: list[int], added: list[tuple[int, ...]], gone: set[int],
              pos: dict[int, np.ndarray], limit: float = np.inf) -> float | None:  # fmt: skip
    """Change of the defect when faces ``removed`` are replaced by ``added`` (vertices ``gone``
    disappear, ``pos`` moves vertices); ``None`` when the result is not a valid closed manifold
    or the change exceeds ``limit`` (checked first, as it is the cheap part)."""
    faces, vf, he = mesh.faces, mesh.vf, mesh.he
    delta = 0  # an integer sum, returned as float (exact, so the order of terms is free)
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
        before = len(vf[v])  # closed and edge-manifold: as many faces as edges
        if v in gone:
            delta -= abs(before - 4)
            continue
        after = before + c
        if after < 3:
            return None
        if c:
            delta += abs(after - 4) - abs(before - 4)
    if delta > limit:
        return None
    removed_set = set(removed)
    # directed edges: new ones must not exist elsewhere, and every edge must keep its reverse
    new_he: set[tuple[int, int]] = set()
    for f in added:
        n = len(f)
        for k in range(n):
            e = (f[k], f[(k + 1) % n])
            if e in new_he:
                return None
            owner = he.get(e)
            if owner is not None and owner not in removed_set:
                return None
            new_he.add(e)
    for a, b in new_he:
        if (b, a) not in new_he:
            owner = he.get((b, a))
            if owner is None or owner in removed_set:
                return None
    # an old edge whose partner face is replaced must come back in the new faces
    for fid in removed:
        f = faces[fid]
        n = len(f)
        for k in range(n):
            a, b = f[k], f[(k + 1) % n]
            owner = he.get((b, a))
            if owner is not None and owner not in removed_set and (a, b) not in new_he:
                return None
    P = mesh.P
    for f in added:
        if pos and not pos.keys().isdisjoint(f):
            pts = np.array([pos[x] if x in pos else P[x] for x in f])
        else:
            pts = P[list(f)]
        if not _corner_ok(pts):
            return None
    return float(delta)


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
    for fid in fids:
        f = mesh.faces[fid]
        n = len(f)
        if n != 4:
            for k in range(n):
                edges.add((min(f[k], f[(k + 1) % n]), max(f[k], f[(k + 1) % n])))
            if n >= 6:
                out.extend(("split", fid, k) for k in range(n))
        elif any(len(mesh.vf[x]) != 4 for x in f):
            out.append(("diagonal", fid, 0))
            out.append(("diagonal", fid, 1))
    for v in vids:
        fs = mesh.vf[v]
        if len(fs) and len(fs) != 4:
            for w in mesh.neighbours(v, [mesh.faces[g] for g in fs]):
                edges.add((min(v, w), max(v, w)))
    for a, b in sorted(edges):
        if protected[a] or protected[b]:
            continue
        out.append(("collapse", a, b))
        out.append(("remove", a, b))
        out.append(("rotate", a, b, 1))
        out.append(("rotate", a, b, -1))
    return out


def _try(mesh: _Mesh, op, protected: list[bool], limit: float = np.inf):
    """``(defect change, built operation)`` of a valid operation changing the defect by at most
    ``limit``, else ``None``."""
    built = _build(mesh, op)
    if built is None:
        return None
    faces = mesh.faces
    for fid in built[0]:
        for v in faces[fid]:
            if protected[v]:
                return None
    delta = _evaluate(mesh, *built, limit=limit)
    return None if delta is None else (delta, built)


def _apply(mesh: _Mesh, built):
    """Apply a built operation; returns what :func:`_undo` needs."""
    removed, added, _, pos = built
    old_faces = [mesh.faces[fid] for fid in removed]
    old_pos = {v: mesh.P[v].copy() for v in pos}
    for fid in removed:
        mesh.remove(fid)
    new_ids = [mesh.add(f) for f in added]
    for v, p in pos.items():
        mesh.P[v] = p
    return new_ids, old_faces, old_pos


def _undo(mesh: _Mesh, record) -> None:
    new_ids, old_faces, old_pos = record
    for fid in new_ids:
        mesh.remove(fid)
    for f in old_faces:
        mesh.add(f)
    for v, p in old_pos.items():
        mesh.P[v] = p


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
        # a moved defect (one or two irregular elements) needs another one around to cancel with
        near = _grow(mesh, {v for fid in t[1][0] for v in mesh.faces[fid]})
        if _irregular_count(mesh, near) < 3:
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
    return {x for v in verts for g in mesh.vf.get(v, ()) for x in mesh.faces[g]}


def _greedy_round(mesh: _Mesh, protected: list[bool], verts: set[int] | None) -> set[int]:
    """Apply the defect-reducing operations near ``verts`` (all when ``None``), best first and
    non-overlapping; returns the vertices of the new faces."""
    scored = []
    for op in _candidates(mesh, protected, verts):
        t = _try(mesh, op, protected, limit=-1)
        if t is not None and t[0] < 0:
            scored.append((t[0], len(scored), op))
    scored.sort()
    busy: set[int] = set()
    changed: set[int] = set()
    for _, _, op in scored:
        t = _try(mesh, op, protected, limit=-1)
        if t is None or t[0] >= 0:
            continue
        region = {v for fid in t[1][0] for v in mesh.faces[fid]}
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

    Returns
    -------
    faces : list of (k,) int64
    P : (m, 3) float64
    """
    P = np.array(P, dtype=np.float64)
    protected = np.asarray(protected, dtype=bool)
    if protected.shape != (len(P),):
        raise ValueError("protected must be one flag per vertex")
    protected = protected.tolist()  # plain bools: indexing a list is much cheaper per lookup
    mesh = _Mesh(faces, P)
    pair_rounds = pair_rounds if pairs else 0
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
    return [np.array(f, dtype=np.int64) for f in mesh.faces.values()], P
