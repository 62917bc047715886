"""bench/tick_cost.py runs and prints a tick's CPU hot and after idling, beside the machine's own penalty."""

from __future__ import annotations

import json

import pytest
from helpers import load_bench


def test_tick_cost_reports_hot_and_after_idle_per_fleet_size(capsys: pytest.CaptureFixture[str]) -> None:
    rc = load_bench("tick_cost").main(["--vehicles", "4,12", "--ticks", "8", "--idle-ms", "1"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert set(report["vehicles"]) == {"4", "12"}
    assert report["setup"]["separation"] == "on" and report["setup"]["idle_ms"] == 1.0
    for r in report["vehicles"].values():
        hot, idle = r["tick_cpu_ms_hot"], r["tick_cpu_ms_after_idle"]
        assert 0.0 < hot["p50"] <= hot["p99"] and 0.0 < idle["p50"] <= idle["p99"]
    assert report["reference_after_idle_ratio"] > 0.0
