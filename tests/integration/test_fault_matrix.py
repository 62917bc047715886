"""The fault matrix (bench/fault_matrix.py) in CI: every case is fast (~2 s of wall time each,
the DES diamond for 80 s in memory), so CI runs them all, through the bench's command line,
and asserts the issue's expectations per case plus each case's own numbers.

The issue's expectations: no pair ever closer than 2 m, every vehicle ends landed or
holding, the DES formation error <= 0.5 m through a 10 s leader blackout. The other bounds
are regression bands about 1.5-2x what the matrix measures (stated at each).
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from helpers import load_bench

pytestmark = pytest.mark.slow  # minutes of flights: CI runs them, the working tier does not


fm = load_bench("fault_matrix")


@pytest.fixture(scope="module")
def matrix(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("fault_matrix") / "fault_matrix.json"
    rc = fm.main(["--out", str(out)])
    report = json.loads(out.read_text())
    report["_rc"] = rc
    return report


def _case(matrix: dict[str, Any], name: str) -> dict[str, Any]:
    return matrix["cases"][name]


def _events(case: dict[str, Any], name: str) -> list[dict[str, Any]]:
    return [e for e in case["failsafes"] if e["event"] == name]


def test_the_matrix_is_green(matrix: dict[str, Any]) -> None:
    assert matrix["green"], matrix["not_green"]
    assert matrix["_rc"] == 0
    assert set(matrix["cases"]) == {c.name for c in fm.CASES}
    assert matrix["separation_floor_m"] == 2.0 and matrix["blackout_error_bound_m"] == 0.5


@pytest.mark.parametrize("name", [c.name for c in fm.CASES])
def test_every_case_keeps_separation_and_ends_landed_or_holding(matrix: dict[str, Any], name: str) -> None:
    case = _case(matrix, name)
    assert case["min_separation"]["m"] >= 2.0, case["min_separation"]
    for vid, final in case["final"].items():
        assert final["state"] in ("landed", "holding"), (vid, final)
        if final["state"] == "landed":
            assert not final["armed"] and final["height_m"] < 0.1
        else:
            assert final["armed"] and final["speed_m_s"] < 0.1 and final["height_m"] > 1.0


def test_clean_reference(matrix: dict[str, Any]) -> None:
    case = _case(matrix, "clean")
    assert case["ok"] and not case["failsafes"]
    assert case["formation_error_after_formation"]["max_m"] <= 0.04  # B-T2's band (2x), measured 0.027
    assert all(f["state"] == "landed" for f in case["final"].values())
    assert case["min_separation"]["m"] >= 10.0  # the diamond's slots are 10-14 m apart


@pytest.mark.parametrize("name", ["loss_10", "latency_100", "latency_300"])
def test_lossy_or_late_links_fly_on_without_failsafes(matrix: dict[str, Any], name: str) -> None:
    case = _case(matrix, name)
    assert case["ok"], case["error"]
    assert not _events(case, "failsafe_hold") and not _events(case, "failsafe_land")
    # measured 0.027 / 0.031 / 0.056 m
    bound = {"loss_10": 0.05, "latency_100": 0.06, "latency_300": 0.1}[name]
    assert case["formation_error_after_formation"]["max_m"] <= bound
    assert all(f["state"] == "landed" for f in case["final"].values())


@pytest.mark.parametrize("name", ["loss_30", "loss_50"])
def test_heavy_loss_keeps_the_vehicles_in_formation_on_the_diamond(matrix: dict[str, Any], name: str) -> None:
    case = _case(matrix, name)
    # the vehicles still in formation hold it (measured 0.026 / 0.028 m)
    assert case["formation_error_after_formation"]["max_m"] <= 0.05
    assert all(f["state"] == "landed" for f in case["final"].values())


@pytest.mark.parametrize("name", ["loss_30", "loss_50"])
def test_heavy_loss_fires_no_failsafe_while_positions_arrive(matrix: dict[str, Any], name: str) -> None:
    # the ladder runs on position age: 1 Hz HEARTBEATs lost five in a row (0.24 %/s at
    # 30 % loss, 3.1 %/s at 50 %) used to put healthy followers on hold for good
    case = _case(matrix, name)
    assert not _events(case, "failsafe_hold"), case["findings"]
    assert case["ok"], case["error"]


def test_leader_blackout_rides_through_on_the_des_estimator(matrix: dict[str, Any]) -> None:
    case = _case(matrix, "leader_blackout")
    assert case["ok"], case["error"]
    assert case["fault_window_s"] == [40.0, 60.0]  # 10 s blackout + 10 s recovery
    # the bound, on what the vehicles really did (measured 0.22 m)
    assert case["formation_error_fault_window"]["max_m"] <= 0.5
    assert [e["vehicle"] for e in _events(case, "link_lost")] == [1]
    (lost,) = _events(case, "link_lost")
    (back,) = _events(case, "link_restored")
    assert 40.9 <= lost["t_s"] <= 41.3 and 50.0 <= back["t_s"] <= 51.5
    assert not _events(case, "failsafe_hold")
    assert all(f["state"] == "landed" for f in case["final"].values())


def test_a_dying_follower_is_laddered_and_its_autopilot_holds(matrix: dict[str, Any]) -> None:
    case = _case(matrix, "follower_dies")
    assert not case["ok"] and "vehicle 3" in case["error"]
    lost, hold, land = (_events(case, n) for n in ("link_lost", "failsafe_hold", "failsafe_land"))
    assert [e["vehicle"] for e in lost + hold + land] == [3, 3, 3]
    # rungs at the mission's times after the last report: link 1 s, hold 3 s, land 10 s
    assert 40.9 <= lost[0]["t_s"] <= 41.3 and 42.9 <= hold[0]["t_s"] <= 43.3
    assert 49.9 <= land[0]["t_s"] <= 50.3
    # its land command never arrives: ArduPilot's GUID_TIMEOUT stopped it, it hovers in GUIDED
    assert case["final"]["3"]["state"] == "holding" and case["final"]["3"]["mode"] == "GUIDED"
    assert all(case["final"][v]["state"] == "landed" for v in ("1", "2", "4"))
    assert case["formation_error_after_formation"]["max_m"] <= 0.1  # the others: measured 0.061 m
    assert case["min_separation"]["m"] >= 10.0  # the formation passes the hovering vehicle 13.6 m off


def test_a_dead_leader_is_replaced_and_the_diamond_flies_on(matrix: dict[str, Any]) -> None:
    case = _case(matrix, "leader_dies")
    assert not case["ok"] and "vehicle 1" in case["error"]
    (hold,) = _events(case, "failsafe_hold")
    (promoted,) = _events(case, "leader_promoted")
    assert hold["vehicle"] == 1 and 42.9 <= hold["t_s"] <= 43.3 and promoted["t_s"] == hold["t_s"]
    assert not _events(case, "failsafe_abort")  # promoted, not held
    # 10 s after the promotion the survivors are on the diamond behind vehicle 2 (measured 0.018 m)
    assert case["formation_error_after_promotion"]["max_m"] <= 0.04
    assert case["final"]["1"]["state"] == "holding"  # cut off: its own GUID_TIMEOUT stopped it
    assert all(case["final"][v]["state"] == "landed" for v in ("2", "3", "4"))
    assert case["min_separation"]["m"] >= 4.0  # vehicle 3 passes the hovering leader, measured 6.1 m


def test_a_gcs_stall_goes_fail_silent_then_everyone_lands(matrix: dict[str, Any]) -> None:
    case = _case(matrix, "gcs_stall")
    (silent,) = _events(case, "fail_silent")
    assert 42.0 - 0.1 <= silent["t_s"] <= 42.0 + 0.1  # at the first tick after the 2 s hang
    assert _events(case, "failsafe_abort")
    assert case["formation_ended_s"] == pytest.approx(silent["t_s"])
    assert not case["ok"] and "stalled" in case["error"]
    assert all(f["state"] == "landed" and f["mode"] == "LAND" for f in case["final"].values())


def test_wind_gusts_disturb_the_formation_but_it_holds(matrix: dict[str, Any]) -> None:
    case = _case(matrix, "wind_gusts")
    assert case["ok"], case["error"]
    assert not case["failsafes"]
    err = case["formation_error_after_formation"]
    # the wind acts (a calm stub would give the clean 0.027 m) and stays bounded: measured
    # max 1.03 m, mean 0.30 m with 1.5 m/s gusts on tau = 0.2 s followers
    assert 0.1 <= err["max_m"] <= 1.5 and err["mean_m"] <= 0.5
    assert all(f["state"] == "landed" for f in case["final"].values())


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_setup_and_flight_complete_through_30_percent_loss_and_200_ms_from_boot(seed: int) -> None:
    # every command, parameter and stream request resent until its effect is seen: before,
    # 3 of seeds 0-3 aborted in set-up (a parameter sent once; the first stream's ACK
    # counted for the others, which were never sent)
    lossy = next(c for c in fm.CASES if c.name == "lossy_from_boot")
    case = fm.run_case(lossy, seed=seed)
    assert case["ok"], case["error"]
    assert case["checks"]["completed"] and case["green"]
    assert not [e for e in case["failsafes"] if e["event"] != "link_lost"]
    # the diamond holds through it (measured 0.044-0.050 m, clean 0.027 m)
    assert case["formation_error_after_formation"]["max_m"] <= 0.08
