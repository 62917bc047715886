"""A signed flight with an intruder on the network: ``fly`` -> real UDP on 127.0.0.1 ->
the embedded ``sitl_stub`` requiring signatures, while a second "GCS" built with
pymavlink's mavutil (no key, a wrong key, and the right key with stale timestamps, i.e.
recorded traffic played back) keeps commanding disarm, mode changes, setpoints and
parameters to every vehicle. The flight must not notice, every forged frame must be
refused and counted, and the key must appear in no output, log or command line."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import pytest
from helpers import MISSIONS
from pymavlink import mavutil

from gcs_formation.mavlink.signing import SigningKey, signing_timestamp
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import SigningConfig
from gcs_formation.orchestrator.fly import FlyOptions, fly_mission
from gcs_formation.orchestrator.runner import FlightRunner

pytestmark = [pytest.mark.network, pytest.mark.slow]

ENV = "GCS_FORMATION_TEST_SIGNING_KEY"
PASSPHRASE = "not-this-one intruder 2024"
KEY = SigningKey.from_passphrase(PASSPHRASE)
WRONG_KEY = bytes(range(100, 132))
KINDS = ("unsigned", "wrong_key", "stale")


class Intruder(threading.Thread):
    """Another GCS on the network, pymavlink mavutil only, commanding every vehicle."""

    def __init__(
        self, targets: dict[int, tuple[str, int]], period_s: float = 0.2, max_s: float = 120.0
    ) -> None:
        super().__init__(daemon=True)
        self.period_s = period_s
        self.deadline = time.monotonic() + max_s  # stops by itself even if never told
        self.stop = threading.Event()
        self.sent = dict.fromkeys(KINDS, 0)
        self.error: str | None = None
        self.conns: list[tuple[str, int, mavutil.mavfile]] = []
        for sysid, (host, port) in sorted(targets.items()):
            for kind in KINDS:
                # it spoofs the real GCS's ids (255/190), except the wrong-key one
                src = 250 if kind == "wrong_key" else 255
                c = mavutil.mavlink_connection(
                    f"udpout:{host}:{port}", source_system=src, source_component=190, dialect="ardupilotmega"
                )
                if kind == "wrong_key":
                    c.setup_signing(WRONG_KEY, sign_outgoing=True, link_id=0)
                elif kind == "stale":  # the right key, timestamps of two minutes ago
                    c.setup_signing(
                        KEY.secret_bytes(),
                        sign_outgoing=True,
                        link_id=0,
                        initial_timestamp=signing_timestamp(time.time() - 120.0),
                    )
                self.conns.append((kind, sysid, c))

    def _attack(self, kind: str, k: int, c: mavutil.mavfile) -> None:
        m = c.mav
        m.command_long_send(k, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)  # force disarm, in flight
        m.command_long_send(k, 1, 176, 0, 1, 9, 0, 0, 0, 0, 0)  # DO_SET_MODE LAND
        m.set_mode_send(k, 1, 6)  # SET_MODE RTL
        m.set_position_target_local_ned_send(0, k, 1, 1, 3527, 0, 0, 0, 5.0, -5.0, -3.0, 0, 0, 0, 0, 0)
        m.param_set_send(k, 1, b"SIM_SPEED_MAX", 0.1, 9)
        m.command_int_send(k, 1, 0, 21, 0, 0, 0, 0, 0, 0, 0, 0, 0)  # NAV_LAND as COMMAND_INT
        self.sent[kind] += 6

    def run(self) -> None:
        try:
            while not self.stop.is_set() and time.monotonic() < self.deadline:
                for kind, k, c in self.conns:
                    self._attack(kind, k, c)
                self.stop.wait(self.period_s)
        except Exception as exc:  # reported by the test, never swallowed
            self.error = repr(exc)

    def heard_anything(self) -> bool:
        """Did any vehicle answer us (it answers whoever it accepted a frame from)?"""
        for _, _, c in self.conns:
            c.port.setblocking(False)
            try:
                c.port.recv(65535)
                return True
            except BlockingIOError:
                continue
        return False

    def close(self) -> None:
        for _, _, c in self.conns:
            c.close()


def _stub_cmdlines() -> list[str]:
    """Command lines of our child ``sitl_stub`` processes (what ``ps`` shows)."""
    out = []
    me = str(os.getpid())
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if stat.rpartition(")")[2].split()[1] == me and "sitl_stub" in cmd:
            out.append(cmd)
    return out


def _secrets() -> tuple[list[str], list[bytes]]:
    raw = KEY.secret_bytes()
    texts = [PASSPHRASE, raw.hex(), raw.hex().upper()]
    return texts, [raw, *(t.encode() for t in texts)]


def test_signed_flight_shrugs_off_an_intruder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(ENV, PASSPHRASE)  # the key reaches the stub by inheritance only
    monkeypatch.setenv("MAVLINK20", "1")  # mavutil speaks MAVLink 1 (never signed) without it
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    mission = base.model_copy(
        update={
            "timing": base.timing.model_copy(update={"duration_s": 60.0}),
            "flight": base.flight.model_copy(update={"signing": SigningConfig(key_env=ENV)}),
        }
    )
    state: dict[str, object] = {}

    def on_tick(runner: FlightRunner) -> None:
        """Attack from the moment every vehicle is heard until the landing is under way."""
        if "intruder" in state:
            if runner.phase.startswith("end:") and isinstance(state["intruder"], Intruder):
                state["intruder"].stop.set()  # so that all it sent reaches a running stub
            return
        addrs = {sysid: s.addr for (_, sysid), s in runner.router.vehicles.items() if s.addr}
        if len(addrs) == len(mission.vehicle_ids):
            state["cmdlines"] = _stub_cmdlines()
            intruder = Intruder(addrs)  # type: ignore[arg-type]
            intruder.start()
            state["intruder"] = intruder

    try:
        result, metrics = fly_mission(
            mission, path, FlyOptions(out_dir=tmp_path, speedup=5.0, plots=False), on_tick=on_tick
        )
    finally:
        intruder = state.get("intruder")
        if isinstance(intruder, Intruder):
            intruder.stop.set()
            intruder.join(timeout=5)
    assert isinstance(intruder, Intruder), "the intruder never started (vehicles not discovered?)"
    heard = intruder.heard_anything()
    intruder.close()
    out, err = capfd.readouterr()
    assert intruder.error is None, intruder.error

    # the flight completed as if nobody else were there
    assert result.ok, result.error
    rec = result.controller.recording()  # type: ignore[union-attr]
    assert rec.formation_error_m[rec.t_s >= 48.0][:, rec.follower_rows].max() <= 2 * 0.05  # B-T2, 2x
    for vid, rep in result.reports.items():
        assert rep.final_landed and not rep.final_armed, (vid, rep)
    assert metrics["counters"]["invalid_datagrams"] == 0  # all the stub's telemetry verified

    # every forged frame was refused and counted by the stub
    log = (tmp_path / "stub.log").read_text()
    stats = json.loads(next(ln for ln in log.splitlines() if ln.startswith("STATS "))[len("STATS ") :])
    assert all(n > 100 for n in intruder.sent.values()), intruder.sent
    for kind, counter in (
        ("unsigned", "rejected_unsigned"),
        ("wrong_key", "rejected_bad_signature"),
        ("stale", "rejected_replay"),
    ):
        # every frame sent reached the running stub (loopback UDP; 5 % slack for a stalled
        # reader's overflowing socket buffer), and none was counted twice
        sent = intruder.sent[kind]
        assert 0.95 * sent <= stats[counter] <= sent, (kind, stats, intruder.sent)
    assert (
        stats["codec.bad_signature"]
        == stats["rejected_unsigned"] + stats["rejected_bad_signature"] + stats["rejected_replay"]
    )
    assert not heard  # a vehicle answers whoever it accepts a frame from: nobody answered
    assert "signing on: key " + KEY.fingerprint in log
    events = [json.loads(ln) for ln in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert KEY.fingerprint in next(e for e in events if e["event"] == "start")["signing"]
    refusals = [e for e in events if e["event"] == "statustext" and e["text"].startswith("Signing: refused")]
    assert {e["vehicle"] for e in refusals} == set(mission.vehicle_ids)

    # the stub got the variable's name, never the key
    cmdlines = state["cmdlines"]
    assert isinstance(cmdlines, list) and len(cmdlines) == 1 and f"--signing-key-env {ENV}" in cmdlines[0]
    texts, blobs = _secrets()
    for t in texts:
        assert t not in cmdlines[0] and t not in out and t not in err
    for name in ("events.jsonl", "stub.log", "metrics.json", "timeseries.csv", "flight.tlog"):
        data = (tmp_path / name).read_bytes()
        assert data, name
        for b in blobs:
            assert b not in data, f"key material in {name}"
