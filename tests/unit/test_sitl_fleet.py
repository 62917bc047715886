"""The fleet loop: datagram coalescing, stream phases and stamps, at-rest physics, and the
real-time loop's batching and lateness accounting (with a fake clock where timing matters)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from gcs_formation.geodesy import GeoPoint, ned_to_geodetic
from gcs_formation.simclock import COOP_SLACK_WALL_S, SharedSimClock
from sitl_stub import fleet as fleet_mod
from sitl_stub.client import GcsClient
from sitl_stub.fleet import Fleet, FleetStats
from sitl_stub.fleet_links import MAX_DATAGRAM_BYTES
from sitl_stub.vehicle_core import VehicleSpec

HOME = GeoPoint(-35.363262, 149.165237, 584.0)
SET_INTERVAL = 511


def specs(n):
    return [
        VehicleSpec(k, ned_to_geodetic((0.0, 5.0 * (k - 1), 0.0), HOME), warmup_s=1.0)
        for k in range(1, n + 1)
    ]


def raw(link):
    out = []
    while batch := link.recv(256):
        out += [data for data, _ in batch]
    return out


@pytest.mark.parametrize(("flavour", "frames_per_datagram"), [("ardupilot", 2), ("px4", 1)])
def test_a_step_is_one_datagram_on_ardupilot_one_frame_each_on_px4(flavour, frames_per_datagram):
    fleet = Fleet(flavour, specs(1), transport="memory")
    gcs = GcsClient(fleet.client_link(1), 1)
    for mid in (32, 33):
        fleet.vehicle(1)._set_interval(mid, 0.05)
        if flavour == "px4":
            fleet.vehicle(1).intervals = {32: 0.05, 33: 0.05}  # only these two streams
    fleet.advance(1.0)
    raw(fleet.client_link(1))
    fleet.advance(2.0)
    datagrams = raw(fleet.client_link(1))
    assert len(datagrams) == pytest.approx(40 * 2 // frames_per_datagram, abs=2)
    kinds = [[m.get_type() for m in gcs.codec.decode(d)] for d in datagrams]
    if frames_per_datagram == 2:  # (the heartbeat joins them once a second)
        assert all({"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"} <= set(k) for k in kinds)
    else:
        assert all(len(k) == 1 for k in kinds)


def test_coalesced_datagrams_stay_below_the_mtu():
    fleet = Fleet("ardupilot", specs(1), transport="memory")
    gcs = GcsClient(fleet.client_link(1), 1)
    fleet.advance(0.1)
    raw(fleet.client_link(1))
    gcs.send("PARAM_REQUEST_LIST", target_system=1, target_component=1)
    gcs.send("PARAM_REQUEST_LIST", target_system=1, target_component=1)
    fleet.advance(0.05)
    datagrams = raw(fleet.client_link(1))
    assert len(datagrams) > 1 and max(map(len, datagrams)) <= MAX_DATAGRAM_BYTES
    values = [m for d in datagrams for m in gcs.codec.decode(d) if m.get_type() == "PARAM_VALUE"]
    n = len(fleet.vehicle(1).params)
    assert [m.param_index for m in values] == list(range(n)) * 2  # in order, none lost


def test_telemetry_is_stamped_with_the_time_it_describes():
    fleet = Fleet("ardupilot", specs(1), transport="memory")
    gcs = GcsClient(fleet.client_link(1), 1)
    gcs.command(SET_INTERVAL, 32, 50_000)
    fleet.advance(3.0)
    gcs.drain()
    stamps = np.array([m.time_boot_ms for m in gcs.of_type("LOCAL_POSITION_NED")])
    gaps = np.diff(stamps)
    # 20 Hz on a 50 Hz physics clock: 40 or 60 ms apart, 50 ms on average; never the same
    # stamp twice (a stamp quantised to the 10 Hz state-machine tick would repeat)
    assert set(gaps.tolist()) <= {40, 60}
    assert gaps.mean() == pytest.approx(50.0, abs=1.0)


def test_stream_phases_are_spread_over_the_fleet():
    n = 200
    fleet = Fleet("ardupilot", specs(n), transport="memory", allow_duplicate_ids=True)
    for v in fleet.vehicles:  # a GCS asks every vehicle for the same streams at once
        v._set_interval(32, 0.05)
        v._set_interval(33, 0.05)
    fleet.advance(1.1)  # positions stream once the EKF has an origin (ArduCopter: after the warm-up)
    per_step = []
    for _ in range(50):
        before = fleet.stats.datagrams_out
        fleet.advance(fleet.dt_s)
        per_step.append(fleet.stats.datagrams_out - before)
    per_step = np.array(per_step)
    mean = n * (20 + 1) * fleet.dt_s  # a datagram per vehicle per 50 ms, heartbeats at 1 Hz
    assert per_step.mean() == pytest.approx(mean, rel=0.1)
    assert per_step.max() <= 1.5 * mean  # not one burst of n datagrams per period


def test_physics_at_rest_is_the_identity_and_does_not_hold_back_the_others():
    fleet = Fleet("ardupilot", specs(3), transport="memory")
    phys = fleet.phys
    fleet.advance(2.0)
    assert phys.pos_ned_m.tolist() == [[0.0, 0.0, 0.0]] * 3
    gcs = GcsClient(fleet.client_link(2), 2)
    gcs.command(176, 1, 4)
    gcs.command(400, 1)
    gcs.command(22, 0, 0, 0, 0, 0, 0, 5.0)
    fleet.advance(10.0)
    assert -phys.pos_ned_m[1, 2] > 4.8
    assert phys.pos_ned_m[[0, 2]].tolist() == [[0.0, 0.0, 0.0]] * 2
    assert phys.vel_ned_m_s[[0, 2]].tolist() == [[0.0, 0.0, 0.0]] * 2


class FakeTime:
    """perf_counter/sleep/thread_time of a wall clock that moves only when told to."""

    def __init__(self) -> None:
        self.now = 1000.0

    def perf_counter(self) -> float:
        return self.now

    monotonic = perf_counter

    def sleep(self, s: float) -> None:
        self.now += max(s, 0.0)

    def thread_time(self) -> float:
        return 0.0

    def time(self) -> float:
        return self.now


@pytest.fixture
def fake_time(monkeypatch):
    ft = FakeTime()
    monkeypatch.setattr(fleet_mod, "time", ft)
    return ft


def udp_fleet(fake_time, stalls):
    fleet = Fleet("ardupilot", specs(1), vehicle_ports=[0], gcs_addrs=[("127.0.0.1", 9)])
    real_step = fleet._step_once

    def step():
        real_step()
        fake_time.now += stalls.get(fleet.stats.steps, 0.0)  # the OS takes the CPU away

    fleet._step_once = step
    fleet._read = lambda timeout_s: fake_time.sleep(timeout_s)  # an epoll wait that times out
    return fleet


def run_closed(fleet: Fleet, **run: Any) -> FleetStats:
    """``fleet.run(**run)``, then close its sockets whatever happened."""
    try:
        return fleet.run(**run)
    finally:
        fleet.close()


def test_real_time_batches_steps_at_high_speedup_without_counting_them_late(fake_time):
    fleet = udp_fleet(fake_time, {})
    try:
        stats = fleet.run(duration_s=4.0, speedup=40.0)  # 200 steps of 0.5 ms wall
    finally:
        fleet.close()
    assert fleet.steps_per_wake == 2  # a wake-up every 1 ms (MIN_WAKE_S) runs 2 steps
    assert stats.steps == 200 and fleet.t == pytest.approx(4.0)
    assert stats.late_steps == 0 and stats.catchup_steps == 0
    assert stats.max_lateness_s == pytest.approx(0.0005)  # the first of each pair
    assert set(stats.lag_steps) <= {"0", "1"} and sum(stats.lag_steps.values()) == 200


def test_real_time_counts_steps_delayed_beyond_their_batch(fake_time):
    fleet = udp_fleet(fake_time, {50: 0.010})  # a 10 ms stall after step 50
    stats = run_closed(fleet, duration_s=4.0, speedup=40.0)
    # steps 51.. were due 0.5, 1.0, ... ms after step 50 and all ran 10 ms after it: those
    # more than one wake period (1 ms) late are late, the 2 the batch allows are not
    assert stats.late_steps == pytest.approx(17, abs=1)
    assert 17 <= stats.catchup_steps <= 21  # run back to back in the wake after the stall
    assert stats.max_lateness_s == pytest.approx(0.0095, abs=1e-6)
    assert sum(stats.lag_steps.values()) == 200 and stats.lag_steps["16-31"] >= 1


def test_real_time_at_1x_wakes_every_step_and_keeps_the_one_step_criterion(fake_time):
    fleet = udp_fleet(fake_time, {10: 0.030})  # 30 ms stall: 1.5 steps of 20 ms
    stats = run_closed(fleet, duration_s=1.0, speedup=1.0)
    assert fleet.steps_per_wake == 1 and stats.steps == 50
    assert stats.late_steps == 0  # step 11 runs 10 ms late, step 12 on time
    fleet = udp_fleet(fake_time, {10: 0.045})
    stats = run_closed(fleet, duration_s=1.0, speedup=1.0)
    assert stats.late_steps == 1  # step 11 ran 25 ms late: more than one step period


# ------------------------------------------------------------------ shared clock (fly's embedded stub)


@pytest.fixture
def shared_clock(tmp_path, fake_time):
    clock = SharedSimClock.create(tmp_path / "clock", speedup=40.0)
    yield clock
    clock.close()


def _anchored_time(clock: SharedSimClock, wall_s: float) -> float:
    """The simulated time the stub's last anchor gives at ``wall_s`` (no extrapolation cap)."""
    sim_s, due_wall_s = clock.anchor()
    return sim_s + (wall_s - due_wall_s) * clock.speedup


def test_shared_clock_slips_over_a_stall_of_the_stub_instead_of_catching_up(fake_time, shared_clock):
    fleet = udp_fleet(fake_time, {50: 0.010})  # the same 10 ms stall as above
    stats = run_closed(fleet, duration_s=4.0, speedup=40.0, shared_clock=shared_clock)
    # no burst: nothing counted late, and one step past its batch where without the shared
    # clock 17-21 were run back to back (the test above)
    assert stats.late_steps == 0 and stats.catchup_steps <= 1
    assert stats.steps == 200 and fleet.t == pytest.approx(4.0)
    counters = shared_clock.counters()
    assert counters["slipped"] == 1 and counters["slipped_wall_s"] == pytest.approx(0.0095, abs=1e-6)
    assert counters["paused_for_gcs"] == 0  # no promise was ever made
    # 200 steps of 0.5 ms plus the 10 ms the stub stood still: simulated time lost none of it
    assert _anchored_time(shared_clock, fake_time.now) == pytest.approx(4.0, abs=0.02 * 2)


def test_shared_clock_holds_time_while_fly_breaks_its_promise_then_runs_on(fake_time, shared_clock):
    fleet = udp_fleet(fake_time, {})
    shared_clock.promise(fake_time.now + 0.001)  # then fly is descheduled for 100 ms
    resumes_at = fake_time.now + 0.100
    real_read = fleet._read

    def read(timeout_s: float) -> None:
        real_read(timeout_s)
        if fake_time.now >= resumes_at:
            shared_clock.promise(fake_time.now + 0.001)  # fly runs again and keeps promising

    fleet._read = read
    stats = run_closed(fleet, duration_s=1.0, speedup=40.0, shared_clock=shared_clock)
    counters = shared_clock.counters()
    # it waited from the end of the slack (3 ms past the promise) until fly was back, in one pause
    assert counters["paused_for_gcs"] == 1
    assert counters["paused_wall_s"] == pytest.approx(0.100 - 0.001 - COOP_SLACK_WALL_S, abs=0.002)
    assert stats.steps == 50 and stats.catchup_steps == 0 and stats.late_steps == 0


def test_shared_clock_waits_at_most_its_cap_for_a_fly_that_died(fake_time, shared_clock):
    fleet = udp_fleet(fake_time, {})
    shared_clock.promise(fake_time.now + 0.001)  # and never again: kill -9
    start = fake_time.now
    stats = run_closed(fleet, duration_s=2.0, speedup=40.0, shared_clock=shared_clock)
    counters = shared_clock.counters()
    assert counters["paused_for_gcs"] == 1
    assert counters["paused_wall_s"] == pytest.approx(shared_clock.wait_cap_wall_s, abs=0.002)
    # then simulated time ran on, so the vehicles' own GUID_TIMEOUT fires
    assert stats.steps == 100
    assert fake_time.now - start == pytest.approx(2.0 / 40.0 + 0.5, abs=0.002)


def test_fly_side_time_is_the_stubs_continuous_and_runs_on_when_it_is_gone(tmp_path, monkeypatch):
    import gcs_formation.simclock as simclock_mod

    wall = FakeTime()
    monkeypatch.setattr(simclock_mod, "time", wall)
    clock = SharedSimClock.create(tmp_path / "clock", speedup=10.0)
    try:
        assert clock.gcs_now_s(own_now_s=3.0) == 3.0  # before the stub publishes: fly's own
        assert clock.wall_until(5.0, now_s=3.0) == 0.2
        clock.publish(100.02, wall.now)  # the step ending at t = 100.02 s is due now
        assert clock.gcs_now_s(own_now_s=3.0) == pytest.approx(3.0)  # offset fixed at the switch
        # fly's time moves in the stub's steps, never between them
        wall.now += 0.001
        assert clock.gcs_now_s(own_now_s=3.01) == pytest.approx(3.0)
        assert clock.wall_until(3.02, now_s=3.0) == pytest.approx(0.001)  # the next step, 2 ms after
        clock.publish(100.04, wall.now + 0.001)
        wall.now += 0.001
        assert clock.gcs_now_s(own_now_s=3.02) == pytest.approx(3.02)
        assert clock.wall_until(3.02, now_s=3.02) == 0.0
        clock.publish(100.01, wall.now)  # an anchor behind fly's time never takes time back
        assert clock.gcs_now_s(own_now_s=3.02) == pytest.approx(3.02)
        wall.now += clock.stale_after_wall_s + 0.2  # gone for good: fly's time runs on
        assert clock.gcs_now_s(own_now_s=20.0) == pytest.approx(2.99 + 0.2 * 10.0)
    finally:
        clock.close()


@pytest.mark.parametrize("with_shared_clock", [False, True])
def test_a_stub_behind_its_clock_still_reads_its_links(fake_time, tmp_path, with_shared_clock):
    """Every step costing twice its period (a host too slow for 40x): the loop never
    catches up, and used to run on without reading, so setpoints sent meanwhile were not
    applied for seconds (GUID_TIMEOUT braked the fleet in D-T1 at 25x)."""
    fleet = udp_fleet(fake_time, {k: 0.001 for k in range(1, 51)})  # 1 ms per 0.5 ms step
    steps_at_read: list[int] = []

    def read(timeout_s: float) -> None:
        steps_at_read.append(fleet.stats.steps)
        fake_time.sleep(timeout_s)

    fleet._read = read
    clock = SharedSimClock.create(tmp_path / "clock", speedup=40.0) if with_shared_clock else None
    try:
        stats = run_closed(fleet, duration_s=1.0, speedup=40.0, shared_clock=clock)
    finally:
        if clock is not None:
            clock.close()
    assert stats.steps == 50
    gaps = np.diff([0, *steps_at_read, stats.steps])
    # never more than MAX_UNREAD_SIM_S (0.2 s, 10 steps of 20 ms) unread; before, all 50
    assert gaps.max() == round(fleet_mod.MAX_UNREAD_SIM_S / fleet.dt_s) == 10
