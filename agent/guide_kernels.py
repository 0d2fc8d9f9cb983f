"""The scan guide's grid search, compiled (numba): the same shortest paths as scipy's dijkstra on the
CSR graph that agent/scan_guide.py builds, without building the graph.

Why compiled: the search is the guide's largest cost (building the CSR matrix, scipy transposing it for
an undirected search, then the search itself: about 2 ms of a plan's 3 on a 26-connected grid of 19^3
cells), and a loop over a cell's 26 neighbours is what a compiled kernel does well and numpy does not.

Why the same answer: Dijkstra's costs are unique, but its predecessors on equal-cost paths depend on the
order cells leave the queue. The scipy the shipped models were trained with (1.17) takes the smallest
cost first and, among equal costs, the larger cell index, and moves a cell only on a strict
improvement; this kernel does the same, with the same floating-point sums, so costs and predecessors
come out bit for bit those of `scipy.sparse.csgraph.dijkstra` (tests/agent/test_guide_kernels.py holds
it to that on random grids; replaying a recorded flight gives the trajectories the agents sent). It
also pins that tie rule: the guide no longer depends on the installed scipy's queue.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# scipy's predecessor of a cell no path reaches.
NO_PREDECESSOR = -9999


@njit(cache=True, nogil=True)
def _take_in_order(cost: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """The order scipy's queue would release these (cost, cell) pairs in: cost ascending, the larger
    cell first among equal costs (cells are distinct)."""
    order = np.argsort(cost)
    i = 0
    while i < order.size:  # each run of equal costs, by cell descending (runs are short: insertion)
        j = i + 1
        while j < order.size and cost[order[j]] == cost[order[i]]:
            j += 1
        for a in range(i + 1, j):
            x = order[a]
            b = a - 1
            while b >= i and cell[order[b]] < cell[x]:
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = x
        i = j
    return order


@njit(cache=True, nogil=True)
def _padded(free: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n^3 grid padded by one blocked cell each side: (open (P,) bool: free cells, the unpadded
    index (P,) of each padded cell). A padded index orders cells as the unpadded one does."""
    wp = n + 2
    open_p = np.zeros(wp**3, np.bool_)
    unpadded = np.full(wp**3, -1, np.int64)
    for i in range(n):
        for j in range(n):
            row, row_p = (i * n + j) * n, ((i + 1) * wp + j + 1) * wp + 1
            for k in range(n):
                open_p[row_p + k] = free[row + k]
                unpadded[row_p + k] = row + k
    return open_p, unpadded


@njit(cache=True, nogil=True)
def _queue(
    v: int,
    total: float,
    cost: np.ndarray,
    head: np.ndarray,
    nxt: np.ndarray,
    prv: np.ndarray,
    width: float,
) -> bool:
    """Set cell v's cost to `total` and list it in that cost's bucket, out of the one it was in; True if
    it was in none (newly queued)."""
    ring = head.size
    old = cost[v]
    queued_before = old < np.inf
    if queued_before:
        if prv[v] >= 0:
            nxt[prv[v]] = nxt[v]
        else:
            head[int(old / width) % ring] = nxt[v]
        if nxt[v] >= 0:
            prv[nxt[v]] = prv[v]
    cost[v] = total
    slot = int(total / width) % ring
    nxt[v], prv[v] = head[slot], -1
    if head[slot] >= 0:
        prv[head[slot]] = v
    head[slot] = v
    return not queued_before


@njit(cache=True, nogil=True)
def shortest_paths(
    free: np.ndarray,
    n: int,
    steps: np.ndarray,
    lengths: np.ndarray,
    start: int,
    first: np.ndarray,
    first_length: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(cost (C,), predecessor (C,) int32) from `start` over the undirected graph of the n^3 grid whose
    edges join free cells (i, j, k) and (i, j, k) + steps[e] (steps (E, 3): each neighbour direction
    once, both ways taken), of length lengths[e], plus the edges (start, first[m]) of length
    first_length[m] > 0: agent/scan_guide.py `_shortest_paths`'s graph and answer. free[start] must be
    False (the start joins the grid only through `first`).

    On the padded grid (_padded) a neighbour is one add away. The queue is a ring of buckets narrower
    than the shortest edge (Dial's), each a linked list of the cells it holds: a cell leaving bucket b
    only reaches cells of later buckets, so a bucket's cells are final when it is opened, and they are
    taken in scipy's order by sorting that bucket alone."""
    cost = np.full(n**3, np.inf)
    pred = np.full(n**3, NO_PREDECESSOR, np.int32)
    cost[start] = 0.0
    if first.size == 0:
        return cost, pred
    shortest = min(lengths.min(), first_length.min())
    if not shortest > 0:
        raise ValueError("guide search: every edge must be longer than zero")
    width = 0.75 * shortest
    # A queued cost lies within the longest edge of the bucket being opened: the ring's size.
    head = np.full(int(max(lengths.max(), first_length.max()) / width) + 3, -1, np.int64)

    wp = n + 2
    open_p, unpadded = _padded(free, n)
    ne = steps.shape[0]
    step = np.empty(2 * ne, np.int64)  # both ways, on the padded grid
    length = np.empty(2 * ne)
    for e in range(ne):
        step[e] = (steps[e, 0] * wp + steps[e, 1]) * wp + steps[e, 2]
        step[ne + e] = -step[e]
        length[e] = length[ne + e] = lengths[e]
    cost_p = np.full(wp**3, np.inf)
    nxt = np.empty(wp**3, np.int64)
    prv = np.empty(wp**3, np.int64)
    came = np.full(wp**3, -1, np.int64)  # the direction (index into step) a cell was last reached by

    queued = 0
    for m in range(first.size):  # the start leaves the queue first, alone (cost 0)
        i, rest = divmod(first[m], n * n)
        j, k = divmod(rest, n)
        v = ((i + 1) * wp + j + 1) * wp + k + 1
        if first_length[m] < cost_p[v]:
            queued += _queue(v, first_length[m], cost_p, head, nxt, prv, width)
    taken = np.empty(wp**3, np.int64)  # padded cells in the order they left the queue
    batch_cost = np.empty(wp**3)
    batch_cell = np.empty(wp**3, np.int64)
    n_taken = 0
    bucket = 0
    while queued > 0:
        slot = bucket % head.size
        bucket += 1
        m = 0
        v = head[slot]
        head[slot] = -1
        while v >= 0:
            batch_cost[m], batch_cell[m] = cost_p[v], v
            m += 1
            v = nxt[v]
        queued -= m
        for i in _take_in_order(batch_cost[:m], batch_cell[:m]):
            v = batch_cell[i]
            open_p[v] = False
            taken[n_taken] = v
            n_taken += 1
            for d in range(2 * ne):
                w = v + step[d]
                if open_p[w]:
                    total = batch_cost[i] + length[d]
                    if total < cost_p[w]:
                        queued += _queue(w, total, cost_p, head, nxt, prv, width)
                        came[w] = d
    for t in range(n_taken):  # back to unpadded cells
        v = taken[t]
        cost[unpadded[v]] = cost_p[v]
        pred[unpadded[v]] = start if came[v] < 0 else unpadded[v - step[came[v]]]
    return cost, pred


def ready() -> None:
    """Load (or compile) the kernels now: a first call costs 0.1-0.2 s from numba's cache and a few
    seconds without it, which a fork server pays once instead of every agent on its first search."""
    free = np.ones(27, np.bool_)
    free[13] = False
    steps = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]], np.int64)
    shortest_paths(free, 3, steps, np.ones(3), 13, np.array([14], np.int64), np.ones(1))
