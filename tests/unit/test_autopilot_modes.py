"""Mode numbers checked against someone else's tables: pymavlink's, for the adapters and the stub.

The adapters (gcs_formation.autopilots) and the simulator (sitl_stub.modes) keep separate
tables on purpose; each is compared with ``mavutil.mode_mapping_acm`` (ArduCopter) and
``mavutil.px4_map`` / ``mavutil.interpret_px4_mode`` (PX4), never with the other.
"""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from gcs_formation.autopilots import ardupilot, mavlink_ids, px4
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
from gcs_formation.mavlink.codec import dialect
from sitl_stub import modes

ACM = mavutil.mode_mapping_acm
# our PX4 mode (main, sub) -> the name pymavlink decodes and its px4_map key
PX4_CASES = [
    ("OFFBOARD", (6, 0), "OFFBOARD"),
    ("Hold = AUTO.LOITER", (4, 3), "LOITER"),
    ("AUTO.TAKEOFF", (4, 2), "TAKEOFF"),
    ("AUTO.LAND", (4, 6), "LAND"),
    ("AUTO.RTL", (4, 5), "RTL"),
    ("POSCTL", (3, 0), "POSCTL"),
]


def _set_mode_main_sub(spec) -> tuple[int, int]:
    """(param2, param3) of a DO_SET_MODE CommandSpec that selects a custom mode."""
    assert spec.command == MAV_CMD_DO_SET_MODE
    assert int(spec.params[0]) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert spec.params[1:3] == (int(spec.params[1]), int(spec.params[2]))  # whole numbers
    return int(spec.params[1]), int(spec.params[2])


# ------------------------------------------------------------------------------ MAVLink ids


#: ours, not in pymavlink's common.xml: the spec dropped MAV_RESULT_CANCELLED and leaves 6 unused,
#: and FORCE_ARM_MAGIC is a param2 value, not an enum entry
NOT_IN_PYMAVLINK = {"MAV_RESULT_CANCELLED": 6, "FORCE_ARM_MAGIC": 21196.0}


def _mavlink_id_names() -> list[str]:
    return [n for n in dir(mavlink_ids) if n.isupper() and isinstance(getattr(mavlink_ids, n), int | float)]


@pytest.mark.parametrize("name", _mavlink_id_names())
def test_mavlink_ids_agree_with_pymavlink(name):
    """Every number in mavlink_ids is that of the dialect we put on the wire: the enum entry of
    that name, or (MSG_<NAME>) the id of message <NAME>."""
    ours = getattr(mavlink_ids, name)
    if name in NOT_IN_PYMAVLINK:
        assert ours == NOT_IN_PYMAVLINK[name] and not hasattr(dialect, name)
    elif name.startswith("MSG_"):
        assert getattr(dialect, f"MAVLINK_MSG_ID_{name.removeprefix('MSG_')}") == ours
    else:
        assert getattr(dialect, name) == ours


def test_mavlink_result_names_are_the_enum_names():
    ours = {v: f"MAV_RESULT_{n}" for v, n in mavlink_ids.MAV_RESULT_NAMES.items()}
    theirs = {v: e.name for v, e in dialect.enums["MAV_RESULT"].items()}
    assert {v: n for v, n in ours.items() if theirs.get(v) != n} == {6: "MAV_RESULT_CANCELLED"}


# ------------------------------------------------------------------------------ ArduCopter


@pytest.mark.parametrize(
    ("name", "table"), [("adapter", ardupilot.COPTER_MODES), ("stub", modes.COPTER_MODES)]
)
def test_copter_table_agrees_with_pymavlink(name, table):
    wrong = {num: (ours, ACM.get(num)) for num, ours in table.items() if ACM.get(num) != ours}
    assert wrong == {}, f"{name}: number -> (ours, pymavlink)"


def test_copter_constants_are_the_named_modes():
    adapter = [ardupilot.GUIDED, ardupilot.LOITER, ardupilot.RTL, ardupilot.LAND, ardupilot.BRAKE]
    assert [ACM[n] for n in adapter] == ["GUIDED", "LOITER", "RTL", "LAND", "BRAKE"]
    stub = [modes.COPTER_GUIDED, modes.COPTER_RTL, modes.COPTER_LAND]
    assert [ACM[n] for n in stub] == ["GUIDED", "RTL", "LAND"]


def test_copter_command_specs_select_the_intended_modes():
    a = ardupilot.ArduPilotCopter()
    got = {
        f: ACM[_set_mode_main_sub(getattr(a, f)())[0]]
        for f in ("hold", "land", "rtl", "formation_mode", "takeoff_mode")
    }
    assert got == {
        "hold": "BRAKE",
        "land": "LAND",
        "rtl": "RTL",
        "formation_mode": "GUIDED",
        "takeoff_mode": "GUIDED",
    }
    assert all(_set_mode_main_sub(getattr(a, f)())[1] == 0 for f in got)


def test_copter_mode_names_decode_as_pymavlink():
    a = ardupilot.ArduPilotCopter()
    assert [a.mode_name(n) for n in sorted(ardupilot.COPTER_MODES)] == [
        ACM[n] for n in sorted(ardupilot.COPTER_MODES)
    ]
    guided = {name: num for num, name in ACM.items()}["GUIDED"]
    assert a.in_formation_mode(guided) and a.in_takeoff_mode(guided)


# ------------------------------------------------------------------------------ PX4


@pytest.mark.parametrize(("label", "main_sub", "pymav_name"), PX4_CASES)
def test_adapter_px4_encoding_agrees_with_pymavlink(label, main_sub, pymav_name):
    assert mavutil.px4_map[pymav_name][1:] == main_sub, label
    cm = px4.custom_mode(*main_sub)
    assert mavutil.interpret_px4_mode(0, cm) == pymav_name
    assert px4.split_mode(cm) == main_sub


@pytest.mark.parametrize(("label", "main_sub", "pymav_name"), PX4_CASES)
def test_stub_px4_encoding_agrees_with_pymavlink(label, main_sub, pymav_name):
    cm = modes.px4_custom_mode(*main_sub)
    assert mavutil.interpret_px4_mode(0, cm) == pymav_name, label
    assert modes.px4_split_mode(cm) == main_sub


def _pymavlink_px4_constants(prefix: str) -> dict[int, str]:
    return {getattr(mavutil, n): n[len(prefix) :] for n in dir(mavutil) if n.startswith(prefix)}


@pytest.mark.parametrize(
    ("name", "main_modes", "auto_sub", "encode"),
    [
        ("adapter", px4.MAIN_MODES, px4.AUTO_SUB, px4.custom_mode),
        ("stub", modes.PX4_MAIN_MODES, modes.PX4_AUTO_SUB_MODES, modes.px4_custom_mode),
    ],
)
def test_px4_tables_agree_with_pymavlink(name, main_modes, auto_sub, encode):
    main_ref = _pymavlink_px4_constants("PX4_CUSTOM_MAIN_MODE_")
    sub_ref = _pymavlink_px4_constants("PX4_CUSTOM_SUB_MODE_AUTO_")
    assert {n: (v, main_ref.get(n)) for n, v in main_modes.items() if main_ref.get(n) != v} == {}, name
    assert {n: (v, sub_ref.get(n)) for n, v in auto_sub.items() if sub_ref.get(n) != v} == {}, name
    # and as decoded from a heartbeat (pymavlink names AUTO modes by their sub mode; READY has none)
    for main, label in main_modes.items():
        if main != mavutil.PX4_CUSTOM_MAIN_MODE_AUTO:
            assert mavutil.interpret_px4_mode(0, encode(main)) == label, name
    for sub, label in auto_sub.items():
        decoded = mavutil.interpret_px4_mode(0, encode(mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, sub))
        assert decoded == ("UNKNOWN" if label == "READY" else label), name


def test_px4_command_specs_select_the_intended_modes():
    p = px4.Px4()
    got = {
        f: mavutil.interpret_px4_mode(0, px4.custom_mode(*_set_mode_main_sub(getattr(p, f)())))
        for f in ("hold", "land", "rtl", "formation_mode", "takeoff_mode")
    }
    assert got == {
        "hold": "LOITER",
        "land": "LAND",
        "rtl": "RTL",
        "formation_mode": "OFFBOARD",
        "takeoff_mode": "LOITER",
    }
    # the DO_SET_MODE params are pymavlink's own set_mode_px4 params for that mode
    assert _set_mode_main_sub(p.formation_mode()) == mavutil.px4_map["OFFBOARD"][1:]
    assert _set_mode_main_sub(p.hold()) == mavutil.px4_map["LOITER"][1:]


def test_px4_mode_names_decode_as_pymavlink():
    p = px4.Px4()
    for _, main_sub, pymav_name in PX4_CASES:
        ours = p.mode_name(px4.custom_mode(*main_sub))
        assert ours.removeprefix("AUTO.") == pymav_name
    assert p.in_takeoff_mode(px4.custom_mode(*mavutil.px4_map["TAKEOFF"][1:]))
    assert p.in_formation_mode(px4.custom_mode(*mavutil.px4_map["OFFBOARD"][1:]))


def test_stub_reports_the_modes_pymavlink_decodes():
    """The stub's own heartbeat custom_mode, decoded by pymavlink, is the mode it is in."""
    from sitl_stub import vehicle

    assert mavutil.interpret_px4_mode(0, modes.px4_custom_mode(*vehicle.HOLD)) == "LOITER"
    names = {key: mavutil.interpret_px4_mode(0, modes.px4_custom_mode(*key)) for key in vehicle.PX4_MODES}
    assert {vehicle.PX4_MODES[k]: n for k, n in names.items()} == {
        "Manual": "MANUAL",
        "Altitude": "ALTCTL",
        "Position": "POSCTL",
        "Acro": "ACRO",
        "Stabilized": "STABILIZED",
        "Offboard": "OFFBOARD",
        "Takeoff": "TAKEOFF",
        "Hold": "LOITER",
        "Mission": "MISSION",
        "Return": "RTL",
        "Land": "LAND",
    }
    assert (ACM[vehicle.GUIDED], ACM[vehicle.RTL], ACM[vehicle.LAND]) == ("GUIDED", "RTL", "LAND")
    assert {ACM[m] for m in vehicle.COPTER_SUPPORTED} == {
        "STABILIZE",
        "ACRO",
        "ALT_HOLD",
        "GUIDED",
        "LOITER",
        "RTL",
        "LAND",
        "POSHOLD",
        "BRAKE",
    }


def test_stub_vehicles_boot_in_the_modes_pymavlink_decodes():
    from sitl_stub.__main__ import build_parser
    from sitl_stub.fleet import Fleet
    from sitl_stub.options import specs_from_args

    specs = specs_from_args(build_parser().parse_args(["--vehicles", "1"]))
    copter = Fleet("ardupilot", specs, transport="memory").vehicle(1)
    px4_vehicle = Fleet("px4", specs, transport="memory").vehicle(1)
    assert (ACM[copter.custom_mode()], copter.mode_name()) == ("STABILIZE", "STABILIZE")
    assert (mavutil.interpret_px4_mode(0, px4_vehicle.custom_mode()), px4_vehicle.mode_name()) == (
        "LOITER",
        "Hold",
    )
