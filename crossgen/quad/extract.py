"""extract.py: from a solved position field to a polygon mesh (Instant Meshes style extraction).

1. Classify each input edge by the lattice offset between its two vertices: same lattice point
   (collapse), a unit step (an output edge), or anything else (ignored).
2. Collapse: union-find over the collapse edges, lowest lattice error first, refusing merges that
   would turn an output edge into a self-loop.
3. Output vertices are the merged sets (weighted mean of their lattice points); output edges the
   unit steps between sets; dangling vertices are pruned.
4. Faces: neighbours are sorted counter-clockwise around each vertex normal and faces are walked
   with the "turn to the previous neighbour" rule. This rotation system makes every edge appear
   in exactly two face sides with opposite directions, so the polygon mesh is closed, edge-manifold
   and consistently oriented by construction.
"""

from __future__ import annotations

import numba
import numpy as np

from crossgen.quad.edges import unique_pairs
from crossgen.quad.position import (
    compat_orientation_extrinsic_4,
    compat_position_extrinsic_index_4,
)
from crossgen.quad.prepare import tangent_frames
from crossgen.quad.smooth import scatter_add


@numba.njit(cache=True)
def _classify(E, V, N, Q, O, S):
    """Per edge: 0 collapse, 1 unit step, 2 ignored; and the lattice error."""
    m = len(E)
    kind = np.full(m, 2, dtype=np.int64)
    err = np.zeros(m)
    for e in range(m):
        i = E[e, 0]
        j = E[e, 1]
        ni = (N[i, 0], N[i, 1], N[i, 2])
        nj = (N[j, 0], N[j, 1], N[j, 2])
        qi, qj = compat_orientation_extrinsic_4(
            (Q[i, 0], Q[i, 1], Q[i, 2]), ni, (Q[j, 0], Q[j, 1], Q[j, 2]), nj
        )
        a0, b0, a1, b1, d2 = compat_position_extrinsic_index_4(
            (V[i, 0], V[i, 1], V[i, 2]), ni, qi, (O[i, 0], O[i, 1], O[i, 2]), S[i],
            (V[j, 0], V[j, 1], V[j, 2]), nj, qj, (O[j, 0], O[j, 1], O[j, 2]), S[j],
        )  # fmt: skip
        da = abs(a0 - a1)
        db = abs(b0 - b1)
        err[e] = d2 / (S[i] * S[j])
        if da == 0 and db == 0:
            kind[e] = 0
        elif da + db == 1:
            kind[e] = 1
    return kind, err


@numba.njit(cache=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@numba.njit(cache=True)
def _collapse_kernel(n, ca, cb, uptr, uidx):
    """Union-find over collapse edges (in order), refusing a merge when some unit edge joins
    the two sets (it would become a self-loop). Sets keep member lists for that check."""
    parent = np.arange(n)
    size = np.ones(n, dtype=np.int64)
    head = np.arange(n)
    tail = np.arange(n)
    nxt = np.full(n, -1, dtype=np.int64)
    for e in range(len(ca)):
        ra = _find(parent, ca[e])
        rb = _find(parent, cb[e])
        if ra == rb:
            continue
        if size[ra] > size[rb]:
            ra, rb = rb, ra
        conflict = False
        x = head[ra]
        while x >= 0 and not conflict:
            for k in range(uptr[x], uptr[x + 1]):
                if _find(parent, uidx[k]) == rb:
                    conflict = True
                    break
            x = nxt[x]
        if conflict:
            continue
        parent[ra] = rb
        size[rb] += size[ra]
        nxt[tail[rb]] = head[ra]
        tail[rb] = tail[ra]
    for i in range(n):
        parent[i] = _find(parent, i)
    return parent


def _collapse(n: int, collapse: np.ndarray, err: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Union-find root of each vertex after conflict-free collapses; ``(n,) int64``.

    Collapse edges are taken lowest lattice error first; ``edges (k, 2)`` are the unit steps.
    """
    from crossgen.quad.hierarchy import csr_from_edges

    order = np.argsort(err, kind="stable")
    uptr, uidx, _ = csr_from_edges(edges, n)
    return _collapse_kernel(n, collapse[order, 0].copy(), collapse[order, 1].copy(), uptr, uidx)


def extract_graph(
    V: np.ndarray,
    N: np.ndarray,
    Q: np.ndarray,
    O: np.ndarray,
    E: np.ndarray,
    S: np.ndarray,
    flags: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Collapse the input graph into the lattice graph.

    Parameters
    ----------
    V, N, Q, O : (n, 3) float64
        Positions, normals, orientation and solved lattice origins of the input vertices.
    E : (e, 2) int64
        Input edges.
    S : (n,) float64
        Lattice spacing per vertex.
    flags : three (n,) bool
        Boundary, feature and corner flags of the input vertices.

    Returns
    -------
    P : (m, 3) float64, PN : (m, 3) float64
        Output vertex positions and normals.
    G : (g, 2) int64
        Output edges.
    out_flags : three (m,) bool
        A flag is set when any merged input vertex has it.
    """
    kind, err = _classify(E, V, N, Q, O, S)
    unit = E[kind == 1]
    root = _collapse(len(V), E[kind == 0], err[kind == 0], unit)
    r_unit = root[unit]
    r_unit = r_unit[r_unit[:, 0] != r_unit[:, 1]]
    has_edge = np.zeros(len(V), dtype=bool)
    has_edge[r_unit.ravel()] = True
    members = np.bincount(root, minlength=len(V))
    keep = has_edge & (members > 0)
    if keep.any():
        keep &= members > members[keep].mean() / 10.0  # spurious sets
    new_id = np.full(len(V), -1, dtype=np.int64)
    new_id[keep] = np.arange(keep.sum())
    m = int(keep.sum())
    vid = new_id[root]  # output vertex of each input vertex (-1 if dropped)
    member = vid >= 0
    wgt = np.exp(-9.0 * np.sum((O - V) ** 2, axis=1) / S**2) + 1e-12
    to = vid[member]
    P = scatter_add(to, O[member] * wgt[member, None], m)
    PN = scatter_add(to, N[member] * wgt[member, None], m)
    wsum = np.bincount(to, weights=wgt[member], minlength=m)
    P /= np.maximum(wsum, 1e-30)[:, None]
    PN /= np.maximum(np.linalg.norm(PN, axis=1, keepdims=True), 1e-30)
    out_flags = []
    for flag in flags:
        f = np.zeros(m, dtype=bool)
        f[vid[member & flag]] = True
        out_flags.append(f)
    G = new_id[r_unit]
    G = G[(G >= 0).all(axis=1)]
    # distinct sorted pairs in lexicographic order: np.unique(np.sort(G, axis=1), axis=0)
    G = unique_pairs(G.min(axis=1), G.max(axis=1), m)[0] if len(G) else np.zeros((0, 2), np.int64)
    return P, PN, G, tuple(out_flags)


def prune_dangling(G: np.ndarray, m: int) -> np.ndarray:
    """Remove vertices of degree one, repeatedly; returns the remaining edges."""
    while len(G):
        deg = np.bincount(G.ravel(), minlength=m)
        ok = (deg[G[:, 0]] > 1) & (deg[G[:, 1]] > 1)
        if ok.all():
            break
        G = G[ok]
    return G


@numba.njit(cache=True)
def _walk_faces(ptr, idx, src, rev):
    """Face cycles of a rotation system; returns (face_ptr, face_idx) over source vertices."""
    ne = len(idx)
    face_of = np.full(ne, -1, dtype=np.int64)
    face_idx = np.zeros(ne, dtype=np.int64)
    face_ptr = np.zeros(ne + 1, dtype=np.int64)
    nf = 0
    k = 0
    for e0 in range(ne):
        if face_of[e0] >= 0:
            continue
        e = e0
        while face_of[e] < 0:
            face_of[e] = nf
            face_idx[k] = src[e]
            k += 1
            r = rev[e]
            b = idx[e]
            deg = ptr[b + 1] - ptr[b]
            e = ptr[b] + (r - ptr[b] - 1 + deg) % deg
        nf += 1
        face_ptr[nf] = k
    return face_ptr[: nf + 1], face_idx[:k]


def walk_faces(P: np.ndarray, PN: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces of the graph ``G (g, 2)`` embedded by sorting neighbours CCW around ``PN``.

    Returns ``(face_ptr (p+1,), face_idx (2g,))``; every edge is in exactly two face sides.
    """
    m = len(P)
    src = np.concatenate([G[:, 0], G[:, 1]])
    dst = np.concatenate([G[:, 1], G[:, 0]])
    e1, e2 = tangent_frames(PN)
    d = P[dst] - P[src]
    ang = np.arctan2(np.einsum("ij,ij->i", d, e2[src]), np.einsum("ij,ij->i", d, e1[src]))
    order = np.lexsort((ang, src))
    src, dst = src[order], dst[order]
    ptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=m), out=ptr[1:])
    key = src * m + dst
    sorted_key_order = np.argsort(key)
    pos = np.searchsorted(key[sorted_key_order], dst * m + src)
    rev = sorted_key_order[pos].astype(np.int64)
    return _walk_faces(ptr, dst.astype(np.int64), src.astype(np.int64), rev)


def manifold_faces(
    P: np.ndarray, PN: np.ndarray, G: np.ndarray, max_rounds: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Faces of ``G`` after removing bridges (edges with the same face on both sides).

    A bridge would give a face that runs along one edge twice; the pure-quad split of such a face
    is not edge-manifold. Bridges are deleted (and dangling vertices pruned) until none is left.

    Returns ``(face_ptr, face_idx)`` as :func:`walk_faces`.
    """
    m = len(P)
    for _ in range(max_rounds):
        face_ptr, face_idx = walk_faces(P, PN, G)
        sizes = np.diff(face_ptr)
        face = np.repeat(np.arange(len(sizes)), sizes)
        nxt = face_idx[
            (np.arange(len(face_idx)) - face_ptr[face] + 1) % sizes[face] + face_ptr[face]
        ]
        key = np.sort(np.stack([face_idx, nxt], 1), axis=1)
        order = np.lexsort((face, key[:, 1], key[:, 0]))
        k, f = key[order], face[order]
        # each undirected edge has exactly two sides, adjacent after the sort
        same = f[0::2] == f[1::2]
        if not same.any():
            return face_ptr, face_idx
        bridge = {tuple(e) for e in k[0::2][same].tolist()}
        G = np.array([e for e in G.tolist() if tuple(e) not in bridge], dtype=np.int64).reshape(
            -1, 2
        )
        G = prune_dangling(G, m)
        if len(G) == 0:
            break
    return walk_faces(P, PN, G)


def remove_diagonals(
    P: np.ndarray, face_ptr: np.ndarray, face_idx: np.ndarray, G: np.ndarray
) -> tuple[np.ndarray, int]:
    """Delete edges between two triangles that together form a well-shaped quad.

    An edge is a diagonal candidate when both its faces are triangles; its score is
    ``|d - e| / min(d, e)`` with ``d`` its length and ``e`` the diagonal of a square with the
    mean side of the quad. Candidates are taken best first, each triangle at most once.

    Returns the remaining edges and the number removed.
    """
    sizes = np.diff(face_ptr)
    tri = np.flatnonzero(sizes == 3)
    if len(tri) < 2:
        return G, 0
    T = face_idx[face_ptr[tri][:, None] + np.arange(3)]  # (t, 3)
    he = np.stack([T, np.roll(T, -1, axis=1)], axis=2).reshape(-1, 2)
    owner = np.repeat(np.arange(len(T)), 3)
    opposite = T[np.repeat(np.arange(len(T)), 3), (np.tile(np.arange(3), len(T)) + 2) % 3]
    key = np.sort(he, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    k, o, opp = key[order], owner[order], opposite[order]
    same = np.flatnonzero((k[1:] == k[:-1]).all(axis=1))
    if len(same) == 0:
        return G, 0
    a, b = k[same, 0], k[same, 1]
    c, d = opp[same], opp[same + 1]
    ok = c != d
    sides = (
        np.linalg.norm(P[a] - P[c], axis=1)
        + np.linalg.norm(P[c] - P[b], axis=1)
        + np.linalg.norm(P[b] - P[d], axis=1)
        + np.linalg.norm(P[d] - P[a], axis=1)
    )
    expected = sides / 4.0 * np.sqrt(2.0)
    diag = np.linalg.norm(P[a] - P[b], axis=1)
    score = np.abs(diag - expected) / np.maximum(np.minimum(diag, expected), 1e-30)
    used = np.zeros(len(T), dtype=bool)
    drop = set()
    for i in np.argsort(score, kind="stable"):
        t0, t1 = o[same[i]], o[same[i] + 1]
        if not ok[i] or used[t0] or used[t1] or score[i] > 0.5:
            continue
        used[t0] = used[t1] = True
        drop.add((int(a[i]), int(b[i])))
    if not drop:
        return G, 0
    keep = np.array([tuple(e) not in drop for e in G.tolist()], dtype=bool)
    return G[keep], len(drop)
