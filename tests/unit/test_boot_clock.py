"""BootClock: vehicle time_boot_ms stamps mapped onto our clock, free of receive jitter."""

import random

import pytest

from gcs_formation.mavlink.boot_clock import BootClock


def test_stamps_map_to_sample_time_despite_jittery_delivery():
    rng = random.Random(7)
    clock = BootClock()
    boot_offset_s = 1234.5  # our clock when the vehicle booted
    worst = 0.0
    for k in range(2000):  # 20 Hz for 100 s
        vehicle_s = 0.05 * k
        delay_s = 0.002 + (rng.expovariate(1 / 0.004) if rng.random() < 0.5 else 0.0)
        now_s = boot_offset_s + vehicle_s + delay_s
        taken = clock.sampled_at(vehicle_s * 1e3, now_s)
        assert taken <= now_s
        if k > 20:
            worst = max(worst, abs(taken - (boot_offset_s + vehicle_s)))
    # the 2 ms floor of the delay remains (unknowable), the up to ~40 ms of jitter does not
    assert worst < 0.004
    assert clock.lost_s == 0.0


def test_follows_a_drifting_vehicle_clock():
    clock = BootClock()
    for k in range(6000):  # 300 s; vehicle crystal 100 ppm slow
        now_s = 0.05 * k
        vehicle_s = now_s * (1 - 1e-4)
        taken = clock.sampled_at(round(vehicle_s * 1e3), now_s + 0.001)
    assert taken == pytest.approx(now_s, abs=0.003)


def test_reboot_restarts_and_frozen_stamp_falls_back_to_receive_time():
    clock = BootClock()
    for k in range(100):
        clock.sampled_at(10_000 + 50 * k, 100.0 + 0.05 * k)
    # reboot: the vehicle clock starts again from 0
    assert clock.sampled_at(0, 105.0) == pytest.approx(105.0)
    assert clock.sampled_at(50, 105.06) == pytest.approx(105.05, abs=1e-3)
    # a device that never fills time_boot_ms: receive time after 0.5 s of no change
    frozen = BootClock()
    times = [frozen.sampled_at(0, 1.0 + 0.05 * k) for k in range(30)]
    assert times[-1] == pytest.approx(1.0 + 0.05 * 29)


def _fly_clock(
    rate_at, seconds: float, seed: int = 3, clock: BootClock | None = None
) -> list[tuple[float, float]]:
    """(our time [s], |taken - truth| [s]) for 20 Hz reports of a vehicle whose clock runs
    ``rate_at(our time)`` vehicle seconds per ours (0 while stalled), delivered with jitter."""
    rng = random.Random(seed)
    clock = clock or BootClock()
    out = []
    ours_s, vehicle_s, next_report_s, dt = 0.0, 0.0, 0.0, 0.001
    while ours_s < seconds:
        ours_s += dt
        vehicle_s += rate_at(ours_s) * dt
        if vehicle_s >= next_report_s:
            next_report_s += 0.05
            delay_s = 0.002 + (rng.expovariate(1 / 0.004) if rng.random() < 0.5 else 0.0)
            taken = clock.sampled_at(round(vehicle_s * 1e3), ours_s + delay_s)
            assert taken <= ours_s + delay_s
            out.append((ours_s, abs(taken - ours_s)))
    return out


def _worst(errors: list[tuple[float, float]], t0: float, t1: float) -> float:
    return max(e for t, e in errors if t0 <= t < t1)


def test_a_vehicle_that_ran_slow_for_a_while_is_followed_not_trailed():
    # a SITL instance on a busy host: 4 % slow for 10 s (0.4 s lost, never caught up), as
    # CI's ArduCopter vehicle 3 ran (2.96x, 2.88x on a 3x clock). The old running minimum
    # (0.2 %/s creep) read its reports as 0.4 s old for minutes afterwards.
    clock = BootClock()
    errors = _fly_clock(lambda t: 0.96 if 20.0 <= t < 30.0 else 1.0, 60.0, clock=clock)
    assert _worst(errors, 5.0, 20.0) < 0.003
    # the slope is followed within a few blocks, and its end too (old clock: 0.376 s, 0.375 s)
    assert _worst(errors, 20.0, 30.0) < 0.07
    assert _worst(errors, 32.0, 60.0) < 0.005
    assert clock.lost_s == 0.0  # a slope, not a stall


@pytest.mark.parametrize("stall_s", [0.4, 1.5])
def test_a_vehicle_clock_that_stalled_is_taken_at_its_new_offset_and_counted_lost(stall_s):
    # the process not scheduled for a while of ours: its clock stops, then runs on (1.5 s:
    # beyond reset_s, the estimate restarts)
    clock = BootClock()
    errors = _fly_clock(lambda t: 0.0 if 20.0 <= t < 20.0 + stall_s else 1.0, 40.0, clock=clock)
    assert _worst(errors, 5.0, 20.0) < 0.003
    assert _worst(errors, 21.5 + stall_s, 40.0) < 0.003  # old clock: 0.395 s after 0.4 s
    assert clock.lost_s == pytest.approx(stall_s, abs=0.01)


def test_follows_a_steadily_slow_vehicle_clock():
    errors = _fly_clock(lambda t: 0.97, 30.0)  # a SITL at 2.91x on our 3x clock
    assert _worst(errors, 5.0, 30.0) < 0.007  # old clock: 0.84 s


def test_a_shared_clock_keeps_its_exact_offset_through_seconds_of_late_reads():
    # the embedded stub's shared clock: fly's clock moves in the stub's 10 ms steps, so a
    # report is read in its own step (exact) or a step or two late; on a busy host every
    # read for seconds can be late. The smallest offset ever seen is the exact one: a
    # windowed minimum took the late one (B-T1 flown: 0.03 m where 0.01 m holds)
    rng = random.Random(11)
    clock = BootClock()
    errors = []
    for k in range(4000):  # 50 Hz for 80 s
        vehicle_s = 0.02 * k
        late = (k // 100) % 3 == 1  # every third 2 s stretch: every read a step late
        steps = rng.choice((1, 2)) if late else rng.choice((0, 0, 0, 1))
        taken = clock.sampled_at(round(vehicle_s * 1e3), 500.0 + vehicle_s + 0.01 * steps)
        errors.append(abs(taken - (500.0 + vehicle_s)))
    # what remains is the crystal relax (2 ms per second of late reads), not the 10 ms step
    assert max(errors[50:]) < 0.0045
    assert clock.lost_s == 0.0 and clock.drift == 0.0


def test_our_own_loop_standing_still_is_not_counted_as_the_vehicle_losing_time():
    # fly not scheduled for 1.5 s of its clock: every report of that while is read late,
    # at once (the backlog), then on time again; the vehicle lost nothing
    clock = BootClock()
    for k in range(2000):  # 20 Hz for 100 s
        vehicle_s = 0.05 * k
        read_s = 10.0 + vehicle_s + 0.002
        if 50.0 <= vehicle_s < 51.5:
            read_s = 10.0 + 51.5 + 0.002  # the backlog, read when we run again
        clock.sampled_at(round(vehicle_s * 1e3), read_s)
    assert clock.lost_s == 0.0
