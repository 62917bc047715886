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
