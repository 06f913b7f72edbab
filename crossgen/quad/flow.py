"""flow.py: min-cost flow for few units of supply on a large sparse graph (numba).

Successive shortest paths with node potentials (Johnson's reduced costs), which is exact: each
unit of supply travels along a cheapest residual path, found by a Dijkstra search that stops at
the first node with unmet demand, and the potentials keep every residual arc's reduced cost
non-negative, so the final flow is a minimum-cost flow (Ahuja, Magnanti and Orlin 1993, 9.7).

The potentials also steer the searches (as the heuristic of an A* search does): now and then
they are *refreshed*, lowered by each node's reduced distance to the nearest unmet demand (one
backward Dijkstra from all demands, stopped once every remaining supply is reached). Any such
distance keeps the reduced costs non-negative, and along a cheapest path from a supply to its
nearest demand they become zero, so the forward searches after a refresh settle little more than
that path. A refresh runs again once the forward searches since the last one have settled as
many nodes as it did. On the ~170k-node dual graphs of the quad extraction (20-100 units) this
settles 3-4 times fewer nodes than plain successive shortest paths. The nodes are renumbered in
breadth-first order first, so that a search touches memory that lies close together.
"""

from __future__ import annotations

import numba
import numpy as np

_INF = np.int64(1) << 60
_HUB_DEGREE = 64  # breadth-first renumbering does not expand through nodes of higher degree


@numba.njit(cache=True)
def _offsets(n, tail, head):
    """CSR offsets ``(n + 1,)`` of the arcs and their reverses, grouped by node."""
    ptr = np.zeros(n + 1, dtype=np.int64)
    for k in range(len(tail)):
        ptr[tail[k] + 1] += 1
        ptr[head[k] + 1] += 1
    for v in range(n):
        ptr[v + 1] += ptr[v]
    return ptr


@numba.njit(cache=True)
def _residual(n, tail, head, capacity, cost):
    """Residual graph in CSR form: arc ``k`` and its reverse, grouped by their tails.

    Returns ``ptr (n + 1,), to, cap, cst, rev (2 m,)`` and ``fwd (m,)``, the residual index of
    each input arc (its reverse is ``rev[fwd]``).
    """
    m = len(tail)
    ptr = _offsets(n, tail, head)
    fill = ptr[:-1].copy()
    to = np.zeros(2 * m, dtype=np.int32)
    cap = np.zeros(2 * m, dtype=np.int64)
    cst = np.zeros(2 * m, dtype=np.int64)
    rev = np.zeros(2 * m, dtype=np.int32)
    fwd = np.zeros(m, dtype=np.int64)
    for k in range(m):
        a = fill[tail[k]]
        fill[tail[k]] += 1
        b = fill[head[k]]
        fill[head[k]] += 1
        to[a] = head[k]
        cap[a] = capacity[k]
        cst[a] = cost[k]
        rev[a] = b
        to[b] = tail[k]
        cap[b] = 0
        cst[b] = -cost[k]
        rev[b] = a
        fwd[k] = a
    return ptr, to, cap, cst, rev, fwd


@numba.njit(cache=True)
def _adjacency(n, tail, head):
    """Undirected CSR adjacency ``ptr (n + 1,), to (2 m,)`` of the arcs."""
    ptr = _offsets(n, tail, head)
    fill = ptr[:-1].copy()
    to = np.zeros(ptr[n], dtype=np.int32)
    for k in range(len(tail)):
        to[fill[tail[k]]] = head[k]
        fill[tail[k]] += 1
        to[fill[head[k]]] = tail[k]
        fill[head[k]] += 1
    return ptr, to


@numba.njit(cache=True)
def _bfs_rank(ptr, to):
    """New number of each node: breadth-first order, hubs placed but not expanded."""
    n = len(ptr) - 1
    rank = np.full(n, -1, dtype=np.int64)
    queue = np.zeros(n, dtype=np.int64)
    tail = 0
    for s in range(n):
        if rank[s] >= 0:
            continue
        rank[s] = tail
        queue[tail] = s
        tail += 1
        head = tail - 1
        while head < tail:
            u = queue[head]
            head += 1
            if ptr[u + 1] - ptr[u] > _HUB_DEGREE:
                continue
            for a in range(ptr[u], ptr[u + 1]):
                v = to[a]
                if rank[v] < 0:
                    rank[v] = tail
                    queue[tail] = v
                    tail += 1
    return rank


@numba.njit(cache=True)
def _ranked_residual(n, tail, head, capacity, cost):
    """:func:`_residual` with the nodes renumbered by :func:`_bfs_rank`, and ``order (n,)``,
    the old number of each new one."""
    rank = _bfs_rank(*_adjacency(n, tail, head))
    m = len(tail)
    rtail = np.zeros(m, dtype=np.int64)
    rhead = np.zeros(m, dtype=np.int64)
    for k in range(m):
        rtail[k] = rank[tail[k]]
        rhead[k] = rank[head[k]]
    ptr, to, cap, cst, rev, fwd = _residual(n, rtail, rhead, capacity, cost)
    order = np.zeros(n, dtype=np.int64)
    for v in range(n):
        order[rank[v]] = v
    return ptr, to, cap, cst, rev, fwd, order


# Heap entries pack (key, node) into one int64, key << _NODE_BITS | node: one comparison orders
# by key, then by node, and the node needs no array of its own.
_NODE_BITS = 24
_NODE_MASK = (1 << _NODE_BITS) - 1
_KEY_LIMIT = 1 << (63 - _NODE_BITS)


@numba.njit(cache=True)
def _sift_up(hk, hpos, i):
    x = hk[i]
    while i > 0:
        p = (i - 1) >> 1
        y = hk[p]
        if x >= y:
            break
        hk[i] = y
        hpos[y & _NODE_MASK] = i
        i = p
    hk[i] = x
    hpos[x & _NODE_MASK] = i


@numba.njit(cache=True)
def _pop(hk, hpos, size):
    """Remove the node of least (key, node) from the binary heap; returns it and the new size."""
    top = hk[0] & _NODE_MASK
    hpos[top] = -1
    size -= 1
    if size > 0:
        x = hk[size]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= size:
                break
            y = hk[c]
            if c + 1 < size and hk[c + 1] < y:
                c += 1
                y = hk[c]
            if y >= x:
                break
            hk[i] = y
            hpos[y & _NODE_MASK] = i
            i = c
        hk[i] = x
        hpos[x & _NODE_MASK] = i
    return top, size


@numba.njit(cache=True, inline="always")
def _push(hk, hpos, size, v, key):
    """Insert ``v`` with ``key`` or lower its key; returns the new heap size."""
    if key >= _KEY_LIMIT:
        raise OverflowError("min-cost flow: a distance beyond the heap's key range")
    i = hpos[v]
    if i < 0:
        i = size
        size += 1
    hk[i] = (key << _NODE_BITS) | v
    _sift_up(hk, hpos, i)
    return size


@numba.njit(cache=True)
def _refresh(ptr, to, rcap, cst, pot, remaining, dist, done, hk, hpos, touched):
    """Lower ``pot`` by each node's reduced distance to the nearest node with unmet demand.

    Backward Dijkstra from every node with ``remaining < 0``, stopped once every node with
    ``remaining > 0`` is settled and no other node is at the last settled distance; every node
    left is lowered by the least distance still in the heap, a lower bound of its own, which
    keeps the reduced costs non-negative and gives no arc from a settled node to an unsettled one
    a zero reduced cost. Returns the number of settled nodes.
    """
    n = len(pot)
    size = 0
    nt = 0
    pending = 0
    for v in range(n):
        if remaining[v] > 0:
            pending += 1
        elif remaining[v] < 0:
            dist[v] = 0
            touched[nt] = v
            nt += 1
            size = _push(hk, hpos, size, v, np.int64(0))
    last = np.int64(0)
    settled = 0
    while size > 0 and (pending > 0 or (hk[0] >> _NODE_BITS) == last):
        v, size = _pop(hk, hpos, size)
        done[v] = True
        settled += 1
        last = dist[v]
        if remaining[v] > 0:
            pending -= 1
        base = dist[v] - pot[v]
        for b in range(ptr[v], ptr[v + 1]):
            if rcap[b] <= 0:  # the capacity of the arc u -> v, the reverse of b
                continue
            u = to[b]
            if done[u]:
                continue
            nd = base - cst[b] + pot[u]  # cst[a] = -cst[b]
            if nd < dist[u]:
                if dist[u] == _INF:
                    touched[nt] = u
                    nt += 1
                dist[u] = nd
                size = _push(hk, hpos, size, u, nd)
    bound = (hk[0] >> _NODE_BITS) if size > 0 else last + 1
    for k in range(size):
        hpos[hk[k] & _NODE_MASK] = -1
    for v in range(n):
        pot[v] -= bound
    for k in range(nt):
        v = touched[k]
        if done[v]:
            pot[v] += bound - dist[v]
        dist[v] = _INF
        done[v] = False
    return settled


@numba.njit(cache=True)
def _ssp(ptr, to, cap, cst, rev, supply, refresh_ratio):
    """Successive shortest paths with refreshed potentials; modifies ``cap`` in place.

    Returns ``(ok, searches, refreshes, settled)``: ``ok`` is ``False`` when some supply has no
    path to a demand; the others count forward searches, refreshes and settled nodes.
    """
    n = len(supply)
    pot = np.zeros(n, dtype=np.int64)
    dist = np.full(n, _INF, dtype=np.int64)
    via = np.full(n, -1, dtype=np.int64)
    done = np.zeros(n, dtype=np.bool_)
    touched = np.zeros(n, dtype=np.int64)
    hk = np.zeros(n, dtype=np.int64)
    hpos = np.full(n, -1, dtype=np.int64)
    remaining = supply.copy()
    rcap = cap[rev]  # rcap[b] = cap[rev[b]], kept in step with cap
    searches = 0
    refreshes = 0
    settled_total = 0
    budget = -1
    for s in range(n):
        while remaining[s] > 0:
            if budget < 0:
                work = _refresh(ptr, to, rcap, cst, pot, remaining, dist, done, hk, hpos, touched)
                settled_total += work
                refreshes += 1
                budget = max(int(refresh_ratio * work), 1)
            searches += 1
            nt = 1
            dist[s] = 0
            touched[0] = s
            size = _push(hk, hpos, 0, s, np.int64(0))
            sink = -1
            settled = 0
            while size > 0:
                u, size = _pop(hk, hpos, size)
                done[u] = True
                settled += 1
                if remaining[u] < 0:
                    sink = u
                    break
                base = dist[u] + pot[u]
                for a in range(ptr[u], ptr[u + 1]):
                    if cap[a] <= 0:
                        continue
                    v = to[a]
                    if done[v]:
                        continue
                    nd = base + cst[a] - pot[v]
                    if nd < dist[v]:
                        if dist[v] == _INF:
                            touched[nt] = v
                            nt += 1
                        dist[v] = nd
                        via[v] = a
                        size = _push(hk, hpos, size, v, nd)
            settled_total += settled
            for k in range(size):
                hpos[hk[k] & _NODE_MASK] = -1
            if sink < 0:
                return False, searches, refreshes, settled_total
            v = sink
            while v != s:
                a = via[v]
                cap[a] -= 1
                cap[rev[a]] += 1
                rcap[rev[a]] -= 1
                rcap[a] += 1
                v = to[rev[a]]
            remaining[s] -= 1
            remaining[sink] += 1
            D = dist[sink]
            for k in range(nt):
                v = touched[k]
                if done[v]:
                    pot[v] += dist[v] - D
                dist[v] = _INF
                via[v] = -1
                done[v] = False
            budget -= settled
    return True, searches, refreshes, settled_total


def min_cost_flow(
    n: int,
    tail: np.ndarray,
    head: np.ndarray,
    capacity: np.ndarray,
    cost: np.ndarray,
    supply: np.ndarray,
    *,
    refresh_ratio: float = 1.0,
    stats: dict | None = None,
) -> np.ndarray:
    """Flow on each arc of a minimum-cost flow meeting ``supply``.

    Parameters
    ----------
    n : int
        Number of nodes.
    tail, head : (a,) int64
        Arcs.
    capacity, cost : (a,) int64
        Non-negative capacities and costs.
    supply : (n,) int64
        Positive at sources, negative at sinks; sums to zero.
    refresh_ratio : float
        The potentials are refreshed once the forward searches since the last refresh have
        settled ``refresh_ratio`` times as many nodes as it did (only the speed depends on it).
    stats : dict, optional
        Filled with ``searches``, ``refreshes`` and ``settled`` (nodes, all searches together).

    Returns
    -------
    flow : (a,) int64
    """
    tail = np.asarray(tail, dtype=np.int64)
    head = np.asarray(head, dtype=np.int64)
    capacity = np.asarray(capacity, dtype=np.int64)
    cost = np.asarray(cost, dtype=np.int64)
    supply = np.asarray(supply, dtype=np.int64)
    if not (len(tail) == len(head) == len(capacity) == len(cost)):
        raise ValueError("tail, head, capacity and cost must have one entry per arc")
    if supply.shape != (n,) or supply.sum() != 0:
        raise ValueError("supply must be (n,) and sum to zero")
    if len(tail) and (min(tail.min(), head.min()) < 0 or max(tail.max(), head.max()) >= n):
        raise ValueError("arc end out of range")
    if (capacity < 0).any() or (cost < 0).any():
        raise ValueError("capacities and costs must be non-negative")
    if 2 * len(tail) >= 2**31:
        raise ValueError("too many arcs")
    if n > _NODE_MASK or int(cost.sum()) >= _KEY_LIMIT // 4:
        raise ValueError(f"at most {_NODE_MASK} nodes and a cost sum below {_KEY_LIMIT // 4}")
    ptr, to, cap, cst, rev, fwd, order = _ranked_residual(n, tail, head, capacity, cost)
    ok, searches, refreshes, settled = _ssp(ptr, to, cap, cst, rev, supply[order], refresh_ratio)
    if stats is not None:
        stats.update(searches=int(searches), refreshes=int(refreshes), settled=int(settled))
    if not ok:
        raise ValueError("min-cost flow: some supply cannot reach a demand")
    return capacity - cap[fwd]
