"""sitl-stub command line: specs from --vehicles / --mission, homes, ports, faults."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs_formation.geodesy import GeoPoint, geodetic_to_ned
from gcs_formation.mavlink.messages import Setpoint
from sitl_stub.__main__ import build_parser, main
from sitl_stub.client import GcsClient
from sitl_stub.fleet import Fleet
from sitl_stub.options import fleet_from_args, specs_from_args

REPO = Path(__file__).resolve().parents[2]


def parse(*argv):
    return build_parser().parse_args(list(argv))


def test_vehicles_get_their_own_homes():
    specs = specs_from_args(
        parse("--vehicles", "3", "--home", "47.0,8.0,400", "--spacing", "10", "--offset", "3:20,-5")
    )
    assert [s.sysid for s in specs] == [1, 2, 3]
    home1 = specs[0].home
    assert tuple(
        geodetic_to_ned(GeoPoint(specs[1].home.lat_deg, specs[1].home.lon_deg, 400), home1)
    ) == pytest.approx((0.0, 10.0, 0.0), abs=1e-3)
    assert tuple(
        geodetic_to_ned(GeoPoint(specs[2].home.lat_deg, specs[2].home.lon_deg, 400), home1)
    ) == pytest.approx((20.0, -5.0, 0.0), abs=1e-3)


def test_mission_vehicles_models_and_homes():
    specs = specs_from_args(
        parse("--mission", str(REPO / "missions" / "diamond.yaml"), "--home", "47.0,8.0,400", "--warmup", "3")
    )
    assert [s.sysid for s in specs] == [1, 2, 3, 4]
    assert specs[0].tau_s == (0.0, 0.0, 0.0)  # 'perfect' model
    assert specs[1].tau_s == (0.2, 0.2, 0.2)
    assert specs[0].yaw_deg == 90 and specs[1].warmup_s == 3
    n, e, _ = geodetic_to_ned(GeoPoint(specs[1].home.lat_deg, specs[1].home.lon_deg, 400), specs[0].home)
    assert (n, e) == pytest.approx((0.0, -25.0), abs=1e-3)


def test_default_ports_follow_the_real_sitls():
    fleet = fleet_from_args(parse("--vehicles", "3", "--vehicle-port", "0"))
    try:
        assert [r["gcs"] for r in fleet.port_map()] == [
            "127.0.0.1:14550",
            "127.0.0.1:14560",
            "127.0.0.1:14570",
        ]
        assert all(str(r["vehicle"]).startswith("127.0.0.1:") for r in fleet.port_map())
    finally:
        fleet.close()
    fleet = fleet_from_args(
        parse("--vehicles", "2", "--autopilot", "px4", "--vehicle-port", "0", "--gcs", "127.0.0.1:24540")
    )
    try:
        assert [r["gcs"] for r in fleet.port_map()] == ["127.0.0.1:24540", "127.0.0.1:24541"]
    finally:
        fleet.close()


def test_fault_flags():
    fleet = fleet_from_args(
        parse(
            "--vehicles",
            "2",
            "--vehicle-port",
            "0",
            "--loss",
            "0.1",
            "--loss-up",
            "0.2",
            "--blackout",
            "5:8:down@2",
            "--blackout",
            "1:2",
            "--die",
            "1:30",
            "--param",
            "GUID_TIMEOUT=2",
        )
    )
    try:
        f1, f2 = (inj.faults for inj in fleet.faults)
        assert (f1.loss_up, f1.loss_down) == (0.2, 0.1)
        assert len(f1.blackouts) == 1 and len(f2.blackouts) == 2
        assert f1.die_at_s == 30 and f2.die_at_s is None
        assert fleet.vehicle(2).params["GUID_TIMEOUT"] == 2.0
    finally:
        fleet.close()


# ------------------------------------------------------------------ bad input: one line, exit 2

GCS_FORM = "HOST:PORT[,HOST:PORT...] with PORT 1..65535"
HOME_FORM = "LAT,LON,ALT (3 numbers: deg, deg, m AMSL)"
OFFSET_FORM = "K:N,E (vehicle id, North and East metres)"
DIE_FORM = "K:T (vehicle id, simulated seconds >= 0)"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--gcs", "nonsense"], f"--gcs 'nonsense': expected {GCS_FORM}, got 'nonsense'"),
        (
            ["--gcs", "127.0.0.1:70000"],
            f"--gcs '127.0.0.1:70000': expected {GCS_FORM}, got '127.0.0.1:70000'",
        ),
        (["--gcs", "127.0.0.1:0"], f"--gcs '127.0.0.1:0': expected {GCS_FORM}, got '127.0.0.1:0'"),
        (["--gcs", ""], f"--gcs '': expected {GCS_FORM}, got ''"),
        (["--gcs", "127.0.0.1:14550,"], f"--gcs '127.0.0.1:14550,': expected {GCS_FORM}, got ''"),
        (["--gcs", "a:1,b:2,c:3"], "--gcs 'a:1,b:2,c:3': expected 1 or 2 addresses, got 3"),
        (
            ["--gcs", "127.0.0.1:65530"],
            "--gcs '127.0.0.1:65530': expected PORT 1..65525 (vehicle 2 streams to PORT+10)",
        ),
        (["--home", "1,2"], f"--home '1,2': expected {HOME_FORM}"),
        (["--home", "a,b,c"], f"--home 'a,b,c': expected {HOME_FORM}"),
        (["--home", "1,2,inf"], f"--home '1,2,inf': expected {HOME_FORM}"),
        (["--home=-90.5,8,400"], "--home '-90.5,8,400': expected latitude in [-90, 90] deg, got -90.5"),
        (["--home", "91,8,400"], "--home '91,8,400': expected latitude in [-90, 90] deg, got 91"),
        (
            ["--home", "90.0000001,8,400"],
            "--home '90.0000001,8,400': expected latitude in [-90, 90] deg, got 90.0000001",
        ),
        (
            ["--home", "47,180.25,400"],
            "--home '47,180.25,400': expected longitude in [-180, 180] deg, got 180.25",
        ),
        (["--home=47,-181,400"], "--home '47,-181,400': expected longitude in [-180, 180] deg, got -181"),
        (["--offset", "3:1"], f"--offset '3:1': expected {OFFSET_FORM}"),
        (["--offset", "x:1,2"], f"--offset 'x:1,2': expected {OFFSET_FORM}"),
        (["--offset", "2"], f"--offset '2': expected {OFFSET_FORM}"),
        (["--offset", "3:1,2"], "--offset '3:1,2': expected K one of the vehicle ids [1, 2], got 3"),
        (
            ["--vehicle-port", "70000"],
            "--vehicle-port 70000: expected 0 (any free port) or 1..65534 (vehicle k of 2 binds BASE+k-1)",
        ),
        (
            ["--vehicle-port", "-1"],
            "--vehicle-port -1: expected 0 (any free port) or 1..65534 (vehicle k of 2 binds BASE+k-1)",
        ),
        (
            ["--vehicle-port", "65535"],  # vehicle 2 would bind 65536
            "--vehicle-port 65535: expected 0 (any free port) or 1..65534 (vehicle k of 2 binds BASE+k-1)",
        ),
        (["--die", "5:10"], "--die '5:10': expected K one of the vehicle ids [1, 2], got 5"),
        (["--die", "0:10"], "--die '0:10': expected K one of the vehicle ids [1, 2], got 0"),
        (["--die", "1:x"], f"--die '1:x': expected {DIE_FORM}"),
        (["--die", "1:-1"], f"--die '1:-1': expected {DIE_FORM}"),
        (["--die", "1"], f"--die '1': expected {DIE_FORM}"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(capsys, argv, message):
    assert main(["--vehicles", "2", "--duration", "0", *argv]) == 2
    out, err = capsys.readouterr()
    assert (out, err) == ("", f"sitl-stub: error: {message}\n")


def test_mission_ids_bound_offset_and_die(capsys):
    diamond = str(REPO / "missions" / "diamond.yaml")
    assert main(["--mission", diamond, "--offset", "7:1,2"]) == 2
    assert (
        capsys.readouterr().err
        == "sitl-stub: error: --offset '7:1,2': expected K one of the vehicle ids [1, 2, 3, 4], got 7\n"
    )
    assert main(["--mission", diamond, "--die", "5:1"]) == 2
    assert (
        capsys.readouterr().err
        == "sitl-stub: error: --die '5:1': expected K one of the vehicle ids [1, 2, 3, 4], got 5\n"
    )


def test_good_edge_values_are_accepted():
    argv = ["--vehicles", "2", "--vehicle-port", "0", "--home=-90,180,0", "--gcs", ":65525", "--die", "2:0"]
    fleet = fleet_from_args(parse(*argv, "--offset", "2:0,0"))
    try:
        assert [r["gcs"] for r in fleet.port_map()] == ["127.0.0.1:65525", "127.0.0.1:65535"]
        assert [inj.faults.die_at_s for inj in fleet.faults] == [None, 0.0]
    finally:
        fleet.close()


def test_bad_die_from_the_shell_is_not_a_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "sitl_stub", "--vehicles", "2", "--die", "5:10"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert "Traceback" not in proc.stderr
    assert (proc.returncode, proc.stderr) == (
        2,
        "sitl-stub: error: --die '5:10': expected K one of the vehicle ids [1, 2], got 5\n",
    )
    assert proc.stdout == ""


# ------------------------------------------------------------------ airframe speed limits


def _mission_with_limits(tmp_path, limits_by_id):
    import yaml

    data = yaml.safe_load((REPO / "missions" / "backstepping_3.yaml").read_text())
    for v in data["vehicles"]:
        if v["id"] in limits_by_id:
            v["limits"] = limits_by_id[v["id"]]
    path = tmp_path / "bs.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_mission_airframe_speed_comes_from_the_mission(tmp_path):
    # back-stepping plants have no speed bound: neither has the airframe (only the sanity bound)
    specs = specs_from_args(parse("--mission", str(REPO / "missions" / "backstepping_3.yaml")))
    assert [s.params["SIM_SPEED_MAX"] for s in specs] == [0.0, 0.0, 0.0]
    path = _mission_with_limits(tmp_path, {2: {"max_speed_m_s": 30.0, "vel_min_ned_m_s": [None, 1.0, None]}})
    specs = specs_from_args(parse("--mission", str(path)))
    assert [s.params["SIM_SPEED_MAX"] for s in specs] == [0.0, 30.0, 0.0]
    fleet = Fleet("ardupilot", specs, transport="memory")
    assert fleet.phys.speed_max_m_s.tolist() == [1000.0, 30.0, 1000.0]
    # per-axis bounds and the side-slip cone are the formation's, not the airframe's
    pigeon = specs_from_args(parse("--mission", str(REPO / "missions" / "pigeon_v5.yaml")))
    assert {s.params["SIM_SPEED_MAX"] for s in pigeon} == {0.0}
    # --param wins over the mission
    specs = specs_from_args(parse("--mission", str(path), "--param", "SIM_SPEED_MAX=20"))
    assert [s.params["SIM_SPEED_MAX"] for s in specs] == [20.0, 20.0, 20.0]


def test_vehicles_get_the_flavour_airframe_default():
    a = specs_from_args(parse("--vehicles", "1"))
    fleet = Fleet("ardupilot", a, transport="memory")
    assert fleet.vehicle(1).params["SIM_SPEED_MAX"] == 11.5
    assert fleet.phys.speed_max_m_s[0] == 11.5
    fleet = Fleet("px4", a, transport="memory")
    assert fleet.vehicle(1).params["SIM_SPEED_MAX"] == 0.0  # PX4: MPC_* bound its velocities


def test_backstepping_vehicle_flies_the_paper_speeds_unclipped():
    specs = specs_from_args(
        parse("--mission", str(REPO / "missions" / "backstepping_3.yaml"), "--warmup", "1")
    )
    fleet = Fleet("ardupilot", specs, transport="memory")
    gcs = GcsClient(fleet.client_link(1), 1)
    fleet.advance(1.1)
    gcs.command(176, 1, 4)
    gcs.command(400, 1)
    gcs.command(22, 0, 0, 0, 0, 0, 0, 10.0)
    fleet.advance(12.0)
    v = fleet.vehicle(1)
    assert v.armed and -v.phys.pos_ned_m[0, 2] > 9.5
    for _ in range(10):  # 1 s at 10 Hz; the mission's model lag is 0.1 s
        gcs.setpoint(Setpoint(vel_ned_m_s=(130.0, 20.0, 0.0)))
        fleet.advance(0.1)
    assert v.phys.vel_ned_m_s[0] == pytest.approx([130.0, 20.0, 0.0], abs=0.01)
