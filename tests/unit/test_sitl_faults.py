"""Faults as configuration: seeded loss, latency/jitter, blackouts per direction, a dying
vehicle, duplicates and reordering; in-process over memory links."""

from __future__ import annotations

import itertools

import pytest

from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint
from sitl_stub.client import GcsClient
from sitl_stub.faults import BlackoutWindow, FaultInjector, LinkFaults
from sitl_stub.fleet import Fleet
from sitl_stub.vehicle_core import VehicleSpec

HOME = GeoPoint(-35.363262, 149.165237, 584.0)


def make(faults, n=1, flavour="ardupilot"):
    specs = [VehicleSpec(k, HOME, warmup_s=1.0) for k in range(1, n + 1)]
    fleet = Fleet(flavour, specs, transport="memory", seed=7, faults=faults)
    return fleet, GcsClient(fleet.client_link(1), 1)


def heartbeat_seqs(gcs):
    return [m.get_header().seq for m in gcs.of_type("HEARTBEAT")]


def test_injector_is_deterministic_and_matches_probabilities():
    f = LinkFaults(loss_up=0.2, duplicate=0.1, reorder=0.1, latency_s=0.05, jitter_s=0.02)
    a, b = FaultInjector(f, 3, 1), FaultInjector(f, 3, 1)
    ra = [a.delays("up", i * 0.01) for i in range(5000)]
    assert ra == [b.delays("up", i * 0.01) for i in range(5000)]
    lost = sum(1 for d in ra if not d) / len(ra)
    assert lost == pytest.approx(0.2, abs=0.02)
    dup = sum(1 for d in ra if len(d) == 2) / len(ra)
    assert dup == pytest.approx(0.08, abs=0.02)
    delays = [x for d in ra for x in d]
    assert min(delays) >= 0.05 and max(delays) <= 0.05 + 0.02 + 0.05 + 1e-12
    assert FaultInjector(f, 4, 1).delays("up", 0.0) is not None


def test_bad_fault_config_is_refused():
    with pytest.raises(FormationError):
        LinkFaults(loss_up=1.5)
    with pytest.raises(FormationError):
        BlackoutWindow(5.0, 4.0)
    with pytest.raises(FormationError):
        BlackoutWindow(1.0, 2.0, "sideways")


def test_downlink_loss_drops_heartbeats():
    fleet, gcs = make(LinkFaults(loss_down=0.5))
    fleet.advance(200.0)
    gcs.drain()
    n = len(gcs.of_type("HEARTBEAT"))
    assert 70 < n < 130


def test_latency_delays_answers():
    fleet, gcs = make(LinkFaults(latency_s=0.3))
    fleet.advance(0.1)
    gcs.send("TIMESYNC", tc1=0, ts1=5)
    fleet.advance(0.5)  # 0.3 up + 0.3 down
    gcs.drain()
    assert not gcs.of_type("TIMESYNC")
    fleet.advance(0.2)
    gcs.drain()
    assert gcs.of_type("TIMESYNC")


def test_blackout_down_only_still_obeys_commands():
    fleet, gcs = make(LinkFaults(blackouts=(BlackoutWindow(2.0, 6.0, "down"),)))
    fleet.advance(2.5)
    gcs.drain()
    before = len(gcs.of_type("HEARTBEAT"))
    gcs.command(400, 1)  # the vehicle hears it, we do not hear the ACK
    fleet.advance(3.0)
    gcs.drain()
    assert len(gcs.of_type("HEARTBEAT")) == before and not gcs.acks(400)
    assert fleet.vehicle(1).armed
    fleet.advance(2.0)
    gcs.drain()
    assert gcs.last("HEARTBEAT").base_mode & 128


def test_blackout_up_drops_commands():
    fleet, gcs = make(LinkFaults(blackouts=(BlackoutWindow(0.0, 5.0, "up"),)))
    fleet.advance(2.0)
    gcs.command(400, 1)
    fleet.advance(1.0)
    gcs.drain()
    assert not fleet.vehicle(1).armed and not gcs.acks(400)
    assert gcs.of_type("HEARTBEAT")  # downlink still flows


def test_vehicle_dies_at_t():
    fleet, gcs = make({2: LinkFaults(die_at_s=3.0)}, n=2)
    gcs2 = GcsClient(fleet.client_link(2), 2)
    fleet.advance(10.0)
    gcs.drain()
    gcs2.drain()
    assert len(gcs.of_type("HEARTBEAT")) >= 10
    beats = gcs2.of_type("HEARTBEAT")
    assert 2 <= len(beats) <= 4
    gcs2.command(400, 1)
    fleet.advance(1.0)
    assert not gcs2.drain()


def test_duplicates_and_reordering_are_visible_in_sequence_numbers():
    fleet, gcs = make(LinkFaults(duplicate=0.3, reorder=0.3, reorder_delay_s=1.5))
    fleet.advance(100.0)
    gcs.drain()
    seqs = heartbeat_seqs(gcs)
    assert len(seqs) > len(set(seqs))  # duplicates
    assert any(b < a for a, b in itertools.pairwise(seqs) if a < 250)  # reordered


def test_same_seed_same_run():
    def run():
        fleet, gcs = make(LinkFaults(loss_down=0.3, jitter_s=0.2, duplicate=0.1))
        fleet.advance(50.0)
        gcs.drain()
        return heartbeat_seqs(gcs)

    assert run() == run()
