"""How one autopilot behaves on the wire, measured with pymavlink: JSON for comparing the
stub with real ArduCopter / PX4 SITL (the facts tests/real_sitl/test_wire_facts.py asserts).

It listens to one vehicle (``--listen udpin:127.0.0.1:PORT``) as a plain GCS would and records,
in the vehicle's own time (``time_boot_ms``, so a SITL speed-up does not matter):

* ``unasked``: the messages it streams before anything is requested (id -> rate [Hz]);
* ``heartbeat``: type, autopilot, custom_mode and base_mode at boot;
* ``sys_status``: the present / enabled / health sensor bits, and the ones present and
  enabled but unhealthy (what MAVProxy reports, e.g. a geofence bit as "fence breach"),
  once none is unhealthy (``healthy_after_s``, vehicle time; ArduCopter 4.7 can still
  report its GPS and pre-arm check unhealthy when its first position arrives), or as last
  seen after 30 s wall (``healthy_after_s`` null);
* ``position_after_s``: vehicle time of the first LOCAL_POSITION_NED once asked for;
* ``interval_ack``: what a SET_MESSAGE_INTERVAL is answered with (command id, result);
* ``velocity_step`` (with ``--fly``): arm, take off to 10 m, then a 1 m/s North velocity
  step in the formation mode: the time to 63 % and 95 % of the step [s, vehicle time].

Usage: ``python bench/wire_probe.py --listen udpin:127.0.0.1:14550 --sysid 1 [--fly]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

from pymavlink import mavutil

ARMED = 128
COPTER_GUIDED = 4
PX4_OFFBOARD = 6 << 16
PX4_HOLD = (4 << 16) | (3 << 24)


class Probe:
    def __init__(self, url: str, sysid: int) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=254, source_component=190, dialect="ardupilotmega"
        )
        self.sysid = sysid
        self.last: dict[str, Any] = {}
        self.boot_s = 0.0
        self._hb_at = 0.0

    def pump(self, wall_s: float, on_msg: Any = None) -> None:
        """Read for ``wall_s`` wall seconds, sending our heartbeat at 2 Hz."""
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            if time.monotonic() >= self._hb_at:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                self._hb_at = time.monotonic() + 0.5
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None or m.get_srcSystem() != self.sysid or m.get_type() == "BAD_DATA":
                continue
            if hasattr(m, "time_boot_ms"):
                self.boot_s = m.time_boot_ms / 1000.0
            self.last[m.get_type()] = m
            if on_msg is not None:
                on_msg(m)

    def command(self, cmd: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)

    def until(self, what: str, predicate: Any, wall_s: float, resend: Any = None) -> bool:
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            if resend is not None:
                resend()
            self.pump(0.25)
            if predicate():
                return True
        print(f"wire_probe: {what} not seen within {wall_s:g} s wall", file=sys.stderr)
        return False


def unasked_rates(p: Probe, wall_s: float) -> dict[str, float]:
    seen: dict[str, list[float]] = {}

    def on(m: Any) -> None:
        seen.setdefault(m.get_type(), []).append(p.boot_s)

    p.pump(wall_s, on)
    rates = {}
    for name, stamps in seen.items():
        span = (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
        rates[name] = round((len(stamps) - 1) / span, 2) if span > 0 else 0.0
    return dict(sorted(rates.items()))


def sys_status_bits(m: Any) -> dict[str, Any]:
    present, enabled, health = (
        m.onboard_control_sensors_present,
        m.onboard_control_sensors_enabled,
        m.onboard_control_sensors_health,
    )
    unhealthy = present & enabled & ~health
    names = {v.name: k for k, v in mavutil.mavlink.enums["MAV_SYS_STATUS_SENSOR"].items()}
    bad = sorted(n for n, bit in names.items() if bit & unhealthy and bit and (bit & (bit - 1)) == 0)
    return {"present": present, "enabled": enabled, "health": health, "unhealthy": bad}


def velocity_step(p: Probe, px4: bool) -> dict[str, Any]:
    """Arm, take off, then a 1 m/s North step; times to 63 % and 95 % [s, vehicle time]."""
    out: dict[str, Any] = {}
    mode = (1, 4, 3) if px4 else (1, COPTER_GUIDED, 0)
    p.until(
        "takeoff mode",
        lambda: (
            p.last.get("HEARTBEAT")
            and p.last["HEARTBEAT"].custom_mode == (PX4_HOLD if px4 else COPTER_GUIDED)
        ),
        60,
        lambda: p.command(176, *mode),
    )
    p.until("armed", lambda: p.last["HEARTBEAT"].base_mode & ARMED, 120, lambda: p.command(400, 1))
    home_alt = p.last["GLOBAL_POSITION_INT"].alt / 1000 - p.last["GLOBAL_POSITION_INT"].relative_alt / 1000
    alt7 = home_alt + 10 if px4 else 10
    p.until(
        "10 m",
        lambda: -p.last["LOCAL_POSITION_NED"].z > 9.0,
        120,
        lambda: p.command(
            22, 0, 0, 0, math.nan if px4 else 0, math.nan if px4 else 0, math.nan if px4 else 0, alt7
        ),
    )

    def sp(vn: float) -> None:
        p.conn.mav.set_position_target_local_ned_send(
            0, p.sysid, 1, 1, 3527, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0
        )

    if px4:
        for _ in range(30):
            sp(0.0)
            p.pump(0.05)
        p.until(
            "offboard",
            lambda: p.last["HEARTBEAT"].custom_mode & 0xFF0000 == PX4_OFFBOARD,
            30,
            lambda: (sp(0.0), p.command(176, 1, 6, 0)),
        )
    samples: list[tuple[float, float]] = []
    t0 = p.boot_s
    end = time.monotonic() + 30.0
    while time.monotonic() < end and p.boot_s - t0 < 15.0:
        sp(1.0)
        p.pump(
            0.05,
            lambda m: samples.append((p.boot_s - t0, m.vx)) if m.get_type() == "LOCAL_POSITION_NED" else None,
        )
    for frac in (0.63, 0.95):
        hit = next((t for t, v in samples if v >= frac), None)
        out[f"t{int(frac * 100)}_s"] = None if hit is None else round(hit, 2)
    out["v_after_5_s"] = round(next((v for t, v in samples if t >= 5.0), math.nan), 3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--listen", required=True)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--unasked-s", type=float, default=3.0, help="wall seconds of listening first")
    ap.add_argument("--fly", action="store_true")
    args = ap.parse_args(argv)
    p = Probe(args.listen, args.sysid)
    report: dict[str, Any] = {}
    p.until("a heartbeat", lambda: "HEARTBEAT" in p.last, 30)
    hb = p.last["HEARTBEAT"]
    report["heartbeat"] = {
        "type": hb.type,
        "autopilot": hb.autopilot,
        "custom_mode": hb.custom_mode,
        "base_mode": hb.base_mode,
    }
    px4 = hb.autopilot == 12
    report["unasked"] = unasked_rates(p, args.unasked_s)
    acks: list[tuple[int, int]] = []

    def on(m: Any) -> None:
        if m.get_type() == "COMMAND_ACK":
            acks.append((m.command, m.result))

    for msg_id in (1, 24, 245, 32, 33, 242):
        p.command(511, msg_id, 1e5 if msg_id in (32, 33) else 5e5)
        p.pump(0.1, on)
    report["interval_ack"] = sorted(set(acks))
    t_ask = p.boot_s
    got_pos = p.until("LOCAL_POSITION_NED", lambda: "LOCAL_POSITION_NED" in p.last, 120)
    report["position_after_s"] = round(p.boot_s, 1) if got_pos else None
    report["position_asked_at_s"] = round(t_ask, 1)
    healthy = p.until(
        "SYS_STATUS with no unhealthy sensor",
        lambda: "SYS_STATUS" in p.last and not sys_status_bits(p.last["SYS_STATUS"])["unhealthy"],
        30,
    )
    report["healthy_after_s"] = round(p.boot_s, 1) if healthy else None
    if "SYS_STATUS" in p.last:
        report["sys_status"] = sys_status_bits(p.last["SYS_STATUS"])
    texts = []
    p.pump(1.0, lambda m: texts.append(m.text) if m.get_type() == "STATUSTEXT" else None)
    if args.fly:
        report["velocity_step"] = velocity_step(p, px4)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
