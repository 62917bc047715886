"""Flight logs: readable up to the last flush, tlog in the format mavlogdump reads."""

from __future__ import annotations

import json
import struct
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as dialect

from gcs_formation.logs import EventLog, TlogWriter, alert_line


def test_event_log_lines_are_json_and_flushed_on_demand(tmp_path: Path) -> None:
    log = EventLog(tmp_path / "events.jsonl", flush_period_s=3600)
    log.write("discovered", 1.5, vehicle=2, autopilot="ardupilot")
    log.flush()
    line = (tmp_path / "events.jsonl").read_text().splitlines()[0]  # readable before close
    rec = json.loads(line)
    assert rec["event"] == "discovered" and rec["vehicle"] == 2 and rec["t_s"] == 1.5
    log.close()


def test_tlog_frames_carry_big_endian_microsecond_stamps(tmp_path: Path) -> None:
    mav = dialect.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = bytes(dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
    log = TlogWriter(tmp_path / "f.tlog", flush_period_s=0.0)  # flush on every write
    log.write(frame, unix_time_s=1_700_000_000.25)
    data = (tmp_path / "f.tlog").read_bytes()
    assert struct.unpack(">Q", data[:8])[0] == 1_700_000_000_250_000
    assert data[8:] == frame
    log.close()


def test_alert_events_reach_the_operator_as_one_line_each(tmp_path: Path) -> None:
    seen: list[str] = []
    log = EventLog(tmp_path / "events.jsonl", on_alert=lambda r: seen.append(alert_line(r)))
    log.write("phase", 1.0, phase="entry")  # routine: file only
    log.write("failsafe_hold", 33.04, vehicle=1, previous="predict", silent_s=3.04)
    log.write("leader_promoted", 33.04, lost=1, leader=2, vehicles=[2, 3, 4])
    log.close()
    assert seen == [
        "t = 33.0 s  failsafe_hold: vehicle=1 previous=predict silent_s=3.04",
        "t = 33.0 s  leader_promoted: lost=1 leader=2 vehicles=[2, 3, 4]",
    ]
    assert len((tmp_path / "events.jsonl").read_text().splitlines()) == 3
