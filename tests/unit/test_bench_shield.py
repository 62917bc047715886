"""bench/shield_cost.py runs, prints its JSON, and its fleets keep the separation."""

from __future__ import annotations

import json

import pytest
from helpers import load_bench


def test_shield_bench_cruise_is_untouched_and_converging_fleets_stay_apart(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc = load_bench("shield_cost").main(["--sizes", "4,16", "--samples", "30"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0
    by = {(r["n"], r["case"]): r for r in report["results"]}
    assert set(by) == {(4, "cruise"), (4, "converge"), (16, "cruise"), (16, "converge")}
    for n in (4, 16):
        assert by[(n, "cruise")]["corrections"] == 0  # a held formation: nothing to do
        assert by[(n, "converge")]["corrections"] > 0  # everyone heading for one point
        assert by[(n, "converge")]["min_distance_m"] >= 2.0 - 0.05
        assert by[(n, "converge")]["uncertified"] == 0
        for case in ("cruise", "converge"):  # today's figure next to the recorded baseline
            r = by[(n, case)]
            assert r["baseline_us_p99"] > 0
            assert r["speedup_p99"] == round(r["baseline_us_p99"] / r["us_per_sample"]["p99"], 1)
    assert report["machine"]["cpus"] >= 1
    assert "baseline_machine" in report
