"""The paced clock's pace: fixed, or found during the run (`auto`)."""

import pytest

from world.pacing import AUTO_START_RTF, MIN_RTF, PaceConfig, Pacer


def test_the_flag_takes_auto_or_a_pace_up_to_real_time():
    auto = PaceConfig.parse("auto")
    assert auto.auto and auto.rtf == AUTO_START_RTF and auto.label() == "auto"
    assert PaceConfig.parse("0.25").rtf == 0.25 and PaceConfig.parse("1").label() == "1"
    for bad in ("0", "-0.5", "0.1", "1.5", "nan", "fast"):
        with pytest.raises(ValueError, match="--rtf"):
            PaceConfig.parse(bad)


def test_a_fixed_pace_stretches_each_tick_and_never_changes():
    pacer = Pacer(PaceConfig(rtf=0.5))
    assert pacer.tick_wall_s(1 / 15) == pytest.approx(2 / 15)
    for tick in range(100):
        assert pacer.observe(tick, asked=16, in_time=0) is None
    assert pacer.pace == 0.5 and not pacer.changes


def fly(pacer: Pacer, ticks: int, answers) -> float:
    """`answers(pace)`: how many of 16 scans are answered in time at that pace. Returns the share
    answered in time over the second half of the ticks."""
    kept = asked = 0
    for tick in range(ticks):
        n = answers(pacer.pace)
        pacer.observe(tick, 16, n)
        if tick >= ticks // 2:
            kept, asked = kept + n, asked + 16
    return kept / asked


def test_auto_slows_down_to_the_pace_the_agents_keep_and_holds_it():
    # Agents that answer everything at 0.4x real time or slower, and a share falling with the pace above.
    def answers(pace: float) -> int:
        return 16 if pace <= 0.4 else int(16 * 0.4 / pace)

    pacer = Pacer(PaceConfig(auto=True))
    held = fly(pacer, 15 * 120, answers)
    assert 0.4 > MIN_RTF
    first = pacer.changes[0]
    assert first["tick"] == 4 and first["rtf"] <= 0.5  # down after the first window, by the shortfall
    # Then held near the fastest pace kept, at the goal's share of scans in time.
    late = [c["rtf"] for c in pacer.changes if c["tick"] > 15 * 60]
    assert late and all(0.4 * 0.85 <= rtf <= 0.4 * 1.05 for rtf in late)
    assert held >= 0.99


def test_auto_goes_back_up_to_real_time_but_never_beyond_it_nor_below_its_floor():
    pacer = Pacer(PaceConfig(auto=True, rtf=0.3))
    fly(pacer, 15 * 60, lambda pace: 16)
    assert pacer.pace == 1.0
    stuck = Pacer(PaceConfig(auto=True))
    fly(stuck, 15 * 60, lambda pace: 0)
    assert stuck.pace == MIN_RTF


def test_a_window_within_the_goal_but_not_perfect_holds_the_pace():
    pacer = Pacer(PaceConfig(auto=True, rtf=0.5, window_ticks=10))
    for tick in range(100):
        # 1 miss in 160 scans per window: 99.4 %, above the 99 % goal, below 100 %.
        pacer.observe(tick, 16, 15 if tick % 10 == 0 else 16)
    assert pacer.pace == 0.5 and not pacer.changes
