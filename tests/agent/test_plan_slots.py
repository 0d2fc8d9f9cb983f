"""Plan slots (agent/plan_slots.py): real flock'd files shared by real processes."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import struct
import time
from pathlib import Path

import pytest

from agent.node import NodeConfig
from agent.plan_slots import COURTESY_S, PlanSlots, parse_plan_slots, slots_for_machine

# Forked, not spawned: the children need no re-import of the project, and start in milliseconds.
CTX = mp.get_context("fork")


def _hold(directory: str, count: int, agent_id: int, held, release) -> None:
    """A child: take a slot, say so, keep it until told (or killed)."""
    slots = PlanSlots(directory, count, agent_id)
    with slots.held():
        held.set()
        release.wait(30)


def _start_holder(tmp_path: Path, count: int, agent_id: int):
    held, release = CTX.Event(), CTX.Event()
    child = CTX.Process(target=_hold, args=(str(tmp_path), count, agent_id, held, release), daemon=True)
    child.start()
    assert held.wait(10), "the child never got a slot"
    return child, release


def _try_in_child(directory: str, count: int, agent_id: int, got) -> None:
    with PlanSlots(directory, count, agent_id).held():
        got.set()


def _waiter(tmp_path: Path, count: int, agent_id: int):
    got = CTX.Event()
    child = CTX.Process(target=_try_in_child, args=(str(tmp_path), count, agent_id, got), daemon=True)
    child.start()
    return child, got


def test_one_slot_is_held_by_one_process_at_a_time(tmp_path):
    holder, release = _start_holder(tmp_path, 1, 0)
    waiter, got = _waiter(tmp_path, 1, 1)
    try:
        assert not got.wait(0.5), "a second process took the only slot while it was held"
        release.set()
        assert got.wait(10), "the slot was given back but the waiter never got it"
    finally:
        for child in (holder, waiter):
            child.join(10)
            child.kill()


def test_a_killed_holder_gives_its_slot_back(tmp_path):
    holder, _ = _start_holder(tmp_path, 1, 0)
    waiter, got = _waiter(tmp_path, 1, 1)
    try:
        assert not got.wait(0.3)
        os.kill(holder.pid, signal.SIGKILL)
        assert got.wait(10), "a SIGKILLed holder kept its slot"
    finally:
        for child in (holder, waiter):
            child.kill()
            child.join(10)


def test_two_slots_let_two_plan_and_hold_the_third(tmp_path):
    first, release_first = _start_holder(tmp_path, 2, 0)
    second, release_second = _start_holder(tmp_path, 2, 0)  # same home slot: takes the free one
    third, got = _waiter(tmp_path, 2, 1)
    try:
        assert not got.wait(0.5), "a third process planned beside two holders of two slots"
        release_second.set()
        assert got.wait(10)
    finally:
        release_first.set()
        for child in (first, second, third):
            child.join(10)
            child.kill()


def test_an_agent_waits_its_courtesy_before_asking_again(tmp_path):
    slots = PlanSlots(tmp_path, 1, 0)
    with slots.held() as waited_ms:
        assert waited_ms >= 0
    released = time.monotonic()
    with slots.held() as waited_ms:
        again = time.monotonic()
    # A lower bound only (sleep never returns early): no flaky upper bound on a shared machine.
    assert again - released >= COURTESY_S
    assert waited_ms >= COURTESY_S * 1e3 * 0.99
    slots.close()


def test_bad_counts_and_ids_are_refused(tmp_path):
    with pytest.raises(ValueError, match="count must be >= 1"):
        PlanSlots(tmp_path, 0, 0)
    with pytest.raises(ValueError, match="agent id must be >= 0"):
        PlanSlots(tmp_path, 1, -1)
    assert parse_plan_slots("off") == 0
    assert parse_plan_slots("auto") == slots_for_machine() >= 1
    assert parse_plan_slots(" 3 ") == 3
    for bad in ("0", "-2", "many", "", "2.5"):
        with pytest.raises(ValueError, match="--plan-slots takes"):
            parse_plan_slots(bad)


def test_node_config_takes_slots_in_real_time_only(tmp_path):
    assert NodeConfig(agent_id=0, plan_slots=2, plan_slot_dir=tmp_path).plan_slots == 2
    with pytest.raises(ValueError, match="real time only"):
        NodeConfig(agent_id=0, sim_time=True, plan_slots=1, plan_slot_dir=tmp_path)
    with pytest.raises(ValueError, match="directory"):
        NodeConfig(agent_id=0, plan_slots=1)
    with pytest.raises(ValueError, match=">= 0"):
        NodeConfig(agent_id=0, plan_slots=-1, plan_slot_dir=tmp_path)


def test_a_hung_holder_does_not_stall_the_agents_queued_on_its_slot(tmp_path):
    """A holder SIGSTOPped on slot 0 (a hung agent, or swarm.py --stop) must not keep the agents whose
    own slot is 0 from the other slot once that one frees."""
    hung, _ = _start_holder(tmp_path, 2, 0)  # takes slot 0, its own
    other, release_other = _start_holder(tmp_path, 2, 0)  # slot 0 taken: takes slot 1
    os.kill(hung.pid, signal.SIGSTOP)
    waiter, got = _waiter(tmp_path, 2, 2)  # its own slot is 0, the hung one's
    try:
        assert not got.wait(0.3)
        release_other.set()  # slot 1 frees
        assert got.wait(5), "the waiter stayed queued on the hung holder's slot"
    finally:
        os.kill(hung.pid, signal.SIGCONT)
        for child in (hung, other, waiter):
            child.kill()
            child.join(10)


def _plan_once(directory: str, count: int, agent_id: int, hung_s: float, result) -> None:
    slots = PlanSlots(directory, count, agent_id, hung_s=hung_s)
    with slots.held() as waited_ms:
        result.put((waited_ms, slots.bypasses))


def test_a_hung_holder_of_the_only_slot_is_bypassed_after_hung_s(tmp_path):
    hung, _ = _start_holder(tmp_path, 1, 0)
    os.kill(hung.pid, signal.SIGSTOP)
    result = CTX.Queue()
    waiter = CTX.Process(target=_plan_once, args=(str(tmp_path), 1, 1, 0.5, result), daemon=True)
    try:
        waiter.start()
        waited_ms, bypasses = result.get(timeout=10)
        assert bypasses == 1 and waited_ms >= 500  # planned without the slot, once it had waited hung_s
    finally:
        os.kill(hung.pid, signal.SIGCONT)
        for child in (hung, waiter):
            child.kill()
            child.join(10)


def test_only_a_holder_that_kept_the_slot_through_the_wait_counts_as_hung(tmp_path):
    slots = PlanSlots(tmp_path, 1, 0, hung_s=0.5)
    fd = os.open(tmp_path / "slot-0", os.O_RDWR)

    def taken_at(t: float) -> None:  # what a holder writes when it takes the slot
        os.pwrite(fd, struct.pack("<d", t), 0)

    now = time.monotonic()
    taken_at(now - 1.0)
    assert slots._home_hung(since=now - 0.6)  # one holder since before a wait of hung_s and more
    taken_at(now - 0.3)
    assert not slots._home_hung(since=now - 0.6)  # it changed hands during the wait
    patient = PlanSlots(tmp_path, 1, 1, hung_s=30.0)  # hung_s far above any stall of a loaded machine
    taken_at(now - 40.0)
    assert not patient._home_hung(since=now - 1.0)  # the wait is younger than hung_s
    os.close(fd)
    slots.close()
    patient.close()
