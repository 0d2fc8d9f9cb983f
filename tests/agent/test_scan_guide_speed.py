"""The fast scan guide (agent/scan_guide.py) against the algorithm it replaced, kept here as the
reference (launch/benchmarks/scan_guide.py keeps it, with the seeded scenes): the guide's output feeds a
trained network, so the two must agree bit for bit, not approximately. Random forest-like scenes,
seeded; closed-loop flights for the memory and the stuck check."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import agent.scan_guide as sg
from agent.scan_guide import ScanGuide, ScanGuideConfig, guide_for
from launch.benchmarks.scan_guide import (
    R,
    RefScanGuide,
    forest,
    random_calls,
    ref_guide,
    ref_segments_clear,
    scan,
)


def same(a, b) -> bool:
    """Same target and exit cell (a third element, the route's clearance, is not the reference's)."""
    (ta, ea), (tb, eb) = a[:2], b[:2]
    return np.array_equal(ta, tb) and (ea is None) == (eb is None) and (ea is None or np.array_equal(ea, eb))


def fly(guide, ref, seed: int, ticks: int, step: float = 0.12) -> int:
    """Fly a drone with `guide` through a seeded forest, `ref` fed the same scans, and check at
    every tick that both give the same target and (with a memory) the same points. The number of
    ticks the straight line was not clear (the grid was searched)."""
    rng = np.random.default_rng(seed)
    trunks = forest(seed, n_trunks=90, extent=16.0)
    position, goal = np.array([-9.0, -9.0, 0.0]), np.array([9.0, 8.0, 0.5])
    searched = 0
    captured = []
    original = sg._guide

    def spy(points, *args):
        captured.append(points)
        return original(points, *args)

    sg._guide = spy
    try:
        for tick in range(ticks):
            points = scan(trunks, position, rng)
            captured.clear()
            target = guide(points, goal - position)
            expected = ref(points, goal - position)
            assert np.array_equal(target, expected), tick
            assert np.array_equal(captured[0], ref.last_points), tick  # the remembered points too
            searched += guide._exit_from_goal is not None
            position = position + step * target / max(np.linalg.norm(target), 1e-9)
    finally:
        sg._guide = original
    return searched


# ---------------------------------------------------------------------------------------------


def test_the_guide_matches_the_reference_bit_for_bit():
    calls = random_calls(seed=3, count=150)
    searched = 0
    for k, args in enumerate(calls):
        out = sg._guide(*args)
        assert same(out, ref_guide(*args)), k
        searched += out[1] is not None
    assert searched > 40  # the grid search, not only the straight line, was compared


@pytest.mark.parametrize("radius", [0.85, 0.55, 1.0, 0.75])
def test_cells_near_is_the_trees_answer_ties_included(radius):
    """Points exactly `radius` from a centre along an axis: cKDTree says not near (strictly
    nearer only); so must _cells_near, which leaves such near ties to the tree."""
    grid = sg._tables(19, 0.5)
    rng = np.random.default_rng(int(radius * 100))
    for _ in range(20):
        points = rng.uniform(-6, 6, (int(rng.integers(1, 300)), 3))
        centres = grid.centres[rng.integers(0, len(grid.centres), 20)]
        axes = np.eye(3)[rng.integers(0, 3, 20)] * rng.choice([-1.0, 1.0], (20, 1))
        points = np.vstack([points, centres + radius * axes, np.round(points[:30] * 10) / 10])
        tree = cKDTree(points)
        expected = np.isfinite(tree.query(grid.centres, distance_upper_bound=radius)[0])
        assert np.array_equal(sg._cells_near(points, radius, grid, lambda tree=tree: tree), expected)


def test_in_sight_is_the_two_segment_checks_ties_included():
    rng = np.random.default_rng(11)
    for k in range(60):
        points = rng.uniform(-4, 4, (int(rng.integers(1, 500)), 3))
        targets = rng.uniform(-4, 4, (int(rng.integers(1, 10)), 3))
        tree = cKDTree(points)
        keep = float(tree.query(np.zeros(3))[0]) - 1e-3 if k % 2 else 0.599
        if k % 5 == 0:  # a point exactly `keep` from a sample: the near tie
            u = np.linspace(0.0, 1.0, max(2, int(np.ceil(np.linalg.norm(targets, axis=1).max() / 0.1)) + 1))[
                1:
            ]
            sample = u[3] * targets[0]
            points = np.vstack([points, sample + [keep, 0.0, 0.0]])
            tree = cKDTree(points)
        view = 0.85
        expected = ref_segments_clear(tree, np.zeros(3), targets, keep) & ref_segments_clear(
            tree, np.zeros(3), targets, view, skip_m=0.5
        )
        assert np.array_equal(sg._in_sight(tree, targets, keep, view), expected), k


def test_voxel_keys_sort_as_unique_rows():
    rng = np.random.default_rng(2)
    keys = rng.integers(-(2**20), 2**20, (500, 3))
    keys[:100] = keys[100:200]  # repeats
    np.testing.assert_array_equal(sg._unpack(np.unique(sg._pack(keys))), np.unique(keys, axis=0))
    with pytest.raises(ValueError, match="from the goal"):
        sg._pack(np.array([[0, 2**20, 0]]))


@pytest.mark.parametrize("size", [0, 1, 2, 300])
def test_sorted_unique_is_numpys_unique(size):
    codes = np.random.default_rng(size).integers(-50, 50, size)  # repeats at 300
    assert np.array_equal(sg._sorted_unique(codes), np.unique(codes))
    assert sg._sorted_unique(codes).dtype == codes.dtype


def test_scan_memory_flight_matches_the_reference():
    """guide_for("scan_memory", R) against the dict-based memory of old, tick by tick: the same
    targets and the very same remembered points (order included) fed to the grid."""
    guide = guide_for("scan_memory", R)
    ref = RefScanGuide(R, guide.config)
    assert fly(guide, ref, seed=1, ticks=140) > 20


def test_a_stuck_flight_with_memory_matches_the_reference():
    """Slow and often stuck: routes get blocked (the blocked-cells part of the grid), voxels expire."""
    config = ScanGuideConfig(memory_calls=12, memory_hits=2, stuck_calls=6)
    guide, ref = ScanGuide(R, config), RefScanGuide(R, config)
    assert fly(guide, ref, seed=4, ticks=90, step=0.03) > 10
    assert guide.blocks > 0 and guide.blocks == ref.blocks
