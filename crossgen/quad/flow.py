"""flow.py: min-cost flow for few units of supply on a large sparse graph (numba).

Successive shortest paths with node potentials (Johnson's reduced costs): each unit of supply
travels along a cheapest residual path found by a Dijkstra search that stops at the first node
with unmet demand, so the work is proportional to the region between a charge and its partner,
not to the graph. With ``k`` units that is ``k`` local searches; general solvers (cost scaling)
touch every node in every phase, which costs seconds on the ~200k-node dual graphs of the
quad extraction for the few dozen units it needs.
"""

from __future__ import annotations

import heapq

import numba
import numpy as np


@numba.njit(cache=True)
def _ssp(n, ptr, head, cap, cost, rev, supply):
    """Successive shortest paths on a residual CSR graph; modifies ``cap`` in place.

    Returns ``False`` when some supply has no path to a demand.
    """
    INF = np.int64(1) << 60
    pot = np.zeros(n, dtype=np.int64)
    dist = np.full(n, INF, dtype=np.int64)
    via = np.full(n, -1, dtype=np.int64)
    done = np.zeros(n, dtype=np.bool_)
    touched = np.zeros(n, dtype=np.int64)
    remaining = supply.copy()
    for s in range(n):
        while remaining[s] > 0:
            nt = 0
            dist[s] = 0
            touched[nt] = s
            nt += 1
            heap = [(np.int64(0), s)]
            sink = -1
            while len(heap) > 0:
                d, u = heapq.heappop(heap)
                if done[u] or d > dist[u]:
                    continue
                done[u] = True
                if remaining[u] < 0:
                    sink = u
                    break
                for a in range(ptr[u], ptr[u + 1]):
                    if cap[a] <= 0:
                        continue
                    v = head[a]
                    nd = d + cost[a] + pot[u] - pot[v]
                    if nd < dist[v]:
                        if dist[v] == INF:
                            touched[nt] = v
                            nt += 1
                        dist[v] = nd
                        via[v] = a
                        heapq.heappush(heap, (nd, v))
            if sink < 0:
                return False
            D = dist[sink]
            for k in range(nt):
                v = touched[k]
                if done[v]:
                    pot[v] += dist[v] - D
            v = sink
            while v != s:
                a = via[v]
                cap[a] -= 1
                cap[rev[a]] += 1
                v = head[rev[a]]
            remaining[s] -= 1
            remaining[sink] += 1
            for k in range(nt):
                v = touched[k]
                dist[v] = INF
                via[v] = -1
                done[v] = False
    return True


def min_cost_flow(
    n: int,
    tail: np.ndarray,
    head: np.ndarray,
    capacity: np.ndarray,
    cost: np.ndarray,
    supply: np.ndarray,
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
    m = len(tail)
    # residual arcs: forward k, backward m + k
    src = np.concatenate([tail, head])
    dst = np.concatenate([head, tail])
    cap = np.concatenate([capacity, np.zeros(m, dtype=np.int64)])
    cst = np.concatenate([cost, -cost])
    order = np.argsort(src, kind="stable")
    pos = np.zeros_like(order)
    pos[order] = np.arange(2 * m)
    partner = np.concatenate([np.arange(m, 2 * m), np.arange(m)])
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=ptr[1:])
    cap_sorted = cap[order].copy()
    ok = _ssp(n, ptr, dst[order], cap_sorted, cst[order], pos[partner[order]], supply)
    if not ok:
        raise ValueError("min-cost flow: some supply cannot reach a demand")
    return capacity - cap_sorted[pos[:m]]
