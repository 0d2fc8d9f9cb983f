"""ScanGuideConfig.route_every / route_phase: the guide's route search at a lower rate than the planner.
Every call keeps the memories as a guide searching each tick does; between searches the last target
stands as the same world point; phases stagger drones; 1 is the guide without the option, bit for bit."""

import dataclasses
import functools

import numpy as np
import pytest

import agent.scan_guide as sg
from agent.planners import DroneConfig, make_planner
from agent.planners.settings import PlannerSettings
from agent.policy.config import PolicyConfig
from agent.policy.model import PolicyNet
from agent.policy.runtime import LearnedPolicy
from agent.projection import Limits
from agent.scan_guide import MEMORY_CALLS, ScanGuide, ScanGuideConfig, guide_for

R = 4.0
GOAL = np.array([14.0, 0.0, 0.0])
TRUNKS = [(3.5, 0.2), (5.5, -1.4), (6.5, 1.1), (8.5, 0.1), (10.0, -0.9)]  # (x, y), world frame
CONFIG = DroneConfig(limits=Limits([3.5] * 3, [20.0, 20.0, 9.6]), horizon=1.0, sensing_range=R, radius=0.15)
MEMORY = ScanGuideConfig(memory_calls=MEMORY_CALLS)


def flight(ticks: int = 45, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(position, scan offsets, goal - position) per tick: a drone weaving toward GOAL behind trunks of
    radius 0.3 m, a few hundred random returns on the trunks within R each tick."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(ticks):
        position = np.array([0.2 * k, 0.3 * np.sin(0.3 * k), 0.1 * np.cos(0.2 * k)])
        angle = rng.uniform(0.0, 2.0 * np.pi, (len(TRUNKS), 250))
        z = rng.uniform(-2.0, 2.0, (len(TRUNKS), 250))
        xy = np.array(TRUNKS)[:, None, :] + 0.3 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        world = np.concatenate([xy, z[..., None]], axis=-1).reshape(-1, 3)
        points = world - position
        points = points[np.linalg.norm(points, axis=1) <= R]
        out.append((position, points, GOAL - position))
    return out


def memory_state(guide: ScanGuide) -> tuple:
    return (guide._codes, guide._hits, guide._last, guide._sorted, guide._slot, guide._tick)


@pytest.fixture
def searches(monkeypatch):
    """The _guide calls made so far (a list, one entry per search)."""
    calls = []
    real = sg._guide

    def counted(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(sg, "_guide", counted)
    return calls


def test_the_flight_is_in_the_way_of_trunks():
    """The synthetic flight actually makes the guide turn (else the tests below prove little)."""
    guide = ScanGuide(R, MEMORY)
    turned = []
    for _, points, goal in flight():
        target = guide(points, goal)
        turned.append(
            np.degrees(
                np.arccos(np.clip(target @ goal / np.linalg.norm(target) / np.linalg.norm(goal), -1, 1))
            )
        )
    assert max(turned) > 10.0 and min(len(points) for _, points, _ in flight()) > 200


@pytest.mark.parametrize("base", [ScanGuideConfig(), MEMORY, ScanGuideConfig(stuck_calls=5)])
def test_every_call_is_the_guide_without_the_option_bit_for_bit(base, searches):
    default, explicit = ScanGuide(R, base), ScanGuide(R, dataclasses.replace(base, route_phase=2))
    assert explicit.config.route_every == 1
    for k, (_, points, goal) in enumerate(flight()):
        a, b = default.aim(points, goal), explicit.aim(points, goal)
        assert np.array_equal(a, b), k
        assert len(searches) == 2 * (k + 1)  # both searched every call
    assert all(
        np.array_equal(x, y) for x, y in zip(memory_state(default), memory_state(explicit), strict=True)
    )
    assert default.blocks == explicit.blocks


def test_between_searches_the_last_target_stays_where_it_was_and_the_memory_keeps_up(searches):
    every_tick = ScanGuide(R, MEMORY)
    sparse = ScanGuide(R, ScanGuideConfig(memory_calls=MEMORY_CALLS, route_every=3))
    skipped, last_world, previous = 0, None, None
    for k, (position, points, goal) in enumerate(flight()):
        every_tick(points, goal)
        before = len(searches)
        target = sparse(points, goal)
        searched = len(searches) > before
        assert searched == (k % 3 == 0), k
        if searched:
            last_world = position + target  # where the route search pointed, world frame
        else:
            skipped += 1
            np.testing.assert_allclose(position + target, last_world, rtol=0, atol=1e-12)
            assert not np.array_equal(target, previous)  # the drone moved: a new offset to the same point
        previous = target
        for x, y in zip(memory_state(every_tick), memory_state(sparse), strict=True):
            assert np.array_equal(x, y), k
        assert (every_tick._best, every_tick._since) == (sparse._best, sparse._since)
    assert skipped == 30


def test_phases_search_on_different_calls(searches):
    guides = [ScanGuide(R, ScanGuideConfig(route_every=3, route_phase=p)) for p in range(3)]
    searched: list[set[int]] = [set(), set(), set()]
    for k, (_, points, goal) in enumerate(flight(ticks=12)):
        for p, guide in enumerate(guides):
            before = len(searches)
            guide.aim(points, goal)
            if len(searches) > before:
                searched[p].add(k)
    for p in range(3):
        assert searched[p] == {0} | {k for k in range(12) if (k + p) % 3 == 0}, p
    later = [s - {0} for s in searched]
    assert not (later[0] & later[1] or later[0] & later[2] or later[1] & later[2])
    assert set.union(*later) == set(range(1, 12))  # one drone of three searches on each tick


def test_a_reset_or_a_blocked_route_searches_at_once(searches):
    guide = ScanGuide(R, ScanGuideConfig(route_every=5, stuck_calls=3))
    _, points, goal = flight()[5]
    for _ in range(2):
        guide(points, goal)
    guide.reset()
    before = len(searches)
    guide(points, goal)  # call 0 after the reset: searched
    assert len(searches) == before + 1
    # Hovering makes no headway: the stuck check blocks the route on the fourth call since the
    # reset (index 3, off phase) and the guide searches again rather than keep the blocked target.
    for k in range(1, 5):
        before, blocks = len(searches), guide.blocks
        guide(points, goal)
        assert len(searches) - before == (1 if guide.blocks > blocks else 0), k
    assert guide.blocks == 1


def test_bad_rates_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="route_every"):
        ScanGuideConfig(route_every=0)
    with pytest.raises(ValueError, match="route_phase"):
        ScanGuideConfig(route_phase=-1)
    with pytest.raises(ValueError, match="route_every"):
        guide_for("straight", R, route_every=0)  # refused whatever the source
    with pytest.raises(ValueError, match="guide_every"):
        make_planner("direct", CONFIG, guide_every=0)


def test_planners_stagger_the_phase_by_agent_id():
    guide = guide_for("scan_memory", R, clearance_m=0.5, route_every=4, route_phase=3)
    assert (guide.config.route_every, guide.config.route_phase, guide.config.clearance_m) == (4, 3, 0.5)
    direct = make_planner("direct", CONFIG, goal_source="scan_guide", guide_every=3, agent_id=7)
    assert (direct.guide.config.route_every, direct.guide.config.route_phase) == (3, 1)
    assert make_planner("direct", CONFIG, goal_source="scan_guide").guide.config.route_every == 1
    # The in-process harness: a planner's settings bound as evaluate and the study bind them
    # (make(agent_id)).
    bound = functools.partial(
        PlannerSettings("direct", goal_source="scan_guide").build, CONFIG, sim_time=True
    )
    assert bound(5).guide.config.route_every == 1
    every_4 = PlannerSettings("direct", goal_source="scan_guide", guide_every=4)
    staggered = functools.partial(every_4.build, CONFIG, sim_time=True)
    assert [staggered(i).guide.config.route_phase for i in range(5)] == [0, 1, 2, 3, 0]


def test_the_learned_policy_keeps_the_rate_out_of_the_checkpoint_config():
    config = PolicyConfig(
        n_points=800,
        goal_source="scan_guide",
        pointnet_widths=(8, 16),
        tnet_widths=(8,),
        traj_widths=(16, 30),
        collision_widths=(16,),
        point_encoder="pointnet_maxpool",
    )
    policy = LearnedPolicy.from_model(PolicyNet(config), tune_allocator=False, guide_every=3, guide_phase=2)
    assert (policy.guide_every, policy.guide_phase) == (3, 2)
    assert (policy.guide.config.route_every, policy.guide.config.route_phase) == (3, 2)
    assert policy.config == config
    every = guide_for("scan_guide", R, clearance_m=config.guide_clearance_m)  # as the runtime builds it
    kept = []
    for k, (_, points, goal) in enumerate(flight(ticks=4)):
        flown = policy.plan(points, np.zeros(3), np.zeros(3), [1.0, 0, 0, 0], goal).goal_target
        expected = every.aim(points, goal)
        if k < 2:  # calls 0 and 1 search (phase 2 of 3): the every-tick guide's very floats
            assert np.array_equal(flown, expected), k
        kept.append(policy.guide._target_from_goal)
    assert np.array_equal(kept[1], kept[2]) and np.array_equal(kept[1], kept[3])  # calls 2, 3 skip
