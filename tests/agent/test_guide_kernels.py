"""The guide's compiled search (agent/guide_kernels.py) is scipy's dijkstra, predecessors and ties
included, on the graph the guide means: _grid's edges between free cells plus the start's first steps.
The guide's output feeds a trained network, so the two must agree bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

import agent.scan_guide as sg
from agent import guide_kernels


def scipy_search(
    n: int, res: float, free: np.ndarray, start: int, first: np.ndarray, first_length: np.ndarray
):
    """The reference: the edge list of _grid masked to free cells, as a CSR matrix, through scipy."""
    centres, src, dst, length, _ = sg._grid(n, res)
    ok = free[src] & free[dst]
    graph = csr_matrix(
        (
            np.concatenate([length[ok], first_length]),
            (np.concatenate([src[ok], np.full(first.size, start)]), np.concatenate([dst[ok], first])),
        ),
        shape=(len(centres),) * 2,
    )
    return dijkstra(graph, directed=False, indices=start, return_predecessors=True)


@pytest.mark.parametrize(("n", "res"), [(19, 0.5), (35, 0.25), (5, 1.0)])
def test_the_compiled_search_is_scipys_dijkstra_ties_included(n: int, res: float) -> None:
    grid = sg._tables(n, res)
    rng = np.random.default_rng(n)
    for trial in range(12):
        # From an empty grid (equal-cost paths everywhere: the tie rule decides every predecessor) to a
        # grid mostly blocked (cells no path reaches).
        free = rng.random(n**3) >= (trial / 12) * 0.8
        start = n**3 // 2
        free[start] = False
        first = np.flatnonzero(free & (grid.norms <= 1.0))
        first = first[rng.random(first.size) < 0.8]
        first_length = np.linalg.norm(grid.centres[first], axis=1)
        cost, pred = sg._shortest_paths(grid, free, start, first, first_length)
        ref_cost, ref_pred = scipy_search(n, res, free, start, first, first_length)
        assert np.array_equal(cost, ref_cost), trial
        assert pred.dtype == ref_pred.dtype and np.array_equal(pred, ref_pred), trial


def test_a_start_with_no_first_step_reaches_nothing() -> None:
    grid = sg._tables(5, 1.0)
    free = np.ones(125, bool)
    free[62] = False
    cost, pred = sg._shortest_paths(grid, free, 62, np.zeros(0, np.int64), np.zeros(0))
    assert cost[62] == 0 and np.isinf(np.delete(cost, 62)).all()
    assert (pred == guide_kernels.NO_PREDECESSOR).all()


def test_a_zero_length_edge_is_refused() -> None:
    grid = sg._tables(5, 1.0)
    free = np.ones(125, bool)
    free[62] = False
    with pytest.raises(ValueError, match="longer than zero"):
        sg._shortest_paths(grid, free, 62, np.array([63]), np.array([0.0]))
