"""gcs-formation fly --connect ID=URL and --gcs-forward URL: every item checked in order,
before anything is flown; a forward that cannot be opened leaks nothing."""

from __future__ import annotations

import os
import socket
from types import SimpleNamespace

import pytest
from click.testing import CliRunner
from helpers import MISSIONS

import gcs_formation.orchestrator.fly as fly_module
from gcs_formation.cli import cli
from gcs_formation.errors import LinkError
from gcs_formation.mission.loader import load_mission

ACCEPTED = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:DEVICE:BAUD or DEVICE,BAUD "
    "(MAVSDK-style: udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT, serial://DEVICE:BAUD)"
)
IDS = "[1, 2, 3, 4]"  # missions/diamond.yaml


@pytest.fixture
def nothing_flown(monkeypatch):
    """Fail the test if fly_mission runs or any socket is created."""
    calls: list[str] = []

    def no_fly(*args, **kwargs):
        calls.append("fly_mission")
        raise AssertionError("fly_mission was called")

    def no_socket(*args, **kwargs):
        calls.append("socket")
        raise AssertionError("a socket was created")

    monkeypatch.setattr(fly_module, "fly_mission", no_fly)
    monkeypatch.setattr(socket, "socket", no_socket)
    return calls


def fly(tmp_path, *connects: str):
    argv = ["fly", str(MISSIONS / "diamond.yaml"), "--quiet", "--out", str(tmp_path / "out")]
    for c in connects:
        argv += ["--connect", c]
    return CliRunner().invoke(cli, argv)


@pytest.mark.parametrize(
    ("connects", "message"),
    [
        # a bad URL is reported even though vehicles 2..4 have no connection at all
        (["1=foo"], f"--connect '1=foo': bad connection string 'foo': {ACCEPTED}"),
        (["1=http://x"], f"--connect '1=http://x': bad connection string 'http://x': {ACCEPTED}"),
        (["2=udp://host"], f"--connect '2=udp://host': bad connection string 'udp://host': {ACCEPTED}"),
        (["3="], f"--connect '3=': bad connection string '': {ACCEPTED}"),
        (
            ["3=udpout://127.0.0.1:70000"],
            "--connect '3=udpout://127.0.0.1:70000': bad connection string 'udpout://127.0.0.1:70000': "
            "port 70000 is not in 1..65535",
        ),
        (
            ["4=tcp:127.0.0.1:0"],
            "--connect '4=tcp:127.0.0.1:0': bad connection string 'tcp:127.0.0.1:0': "
            "port 0 is not in 1..65535",
        ),
        (["x=udpin::14540"], f"--connect 'x=udpin::14540': expected ID=URL with ID one of {IDS}"),
        (["udpin::14540"], f"--connect 'udpin::14540': expected ID=URL with ID one of {IDS}"),
        (["5=udpin::14540"], f"--connect '5=udpin::14540': expected ID=URL with ID one of {IDS}"),
        (
            ["2=udpin::14541", "2=udpin::14542"],
            "--connect 2=... given twice: expected one URL per vehicle",
        ),
        # in order: the first bad item is the one reported
        (
            ["1=udpin::14540", "9=udpin::14541", "2=foo"],
            f"--connect '9=udpin::14541': expected ID=URL with ID one of {IDS}",
        ),
        (["2=foo", "9=udpin::14541"], f"--connect '2=foo': bad connection string 'foo': {ACCEPTED}"),
        # per item: ID, then URL, then duplicate
        (
            ["2=udpin::14541", "2=bogus"],
            f"--connect '2=bogus': bad connection string 'bogus': {ACCEPTED}",
        ),
    ],
)
def test_bad_connect_is_bad_input_before_anything_flies(tmp_path, nothing_flown, connects, message):
    res = fly(tmp_path, *connects)
    assert (res.exit_code, res.stderr) == (2, f"error: {message}\n")
    assert nothing_flown == []
    assert not (tmp_path / "out").exists()


def test_good_connects_reach_fly_mission_as_given(tmp_path, monkeypatch):
    seen = []

    def fake_fly(mission, mission_file, opts, on_tick=None):
        seen.append(opts.connections)
        return SimpleNamespace(ok=True, reports={}), {}

    monkeypatch.setattr(fly_module, "fly_mission", fake_fly)
    res = fly(
        tmp_path,
        "1=udpin://:14540",
        "2= udpout://10.0.0.2:14541 ",
        "3=tcpout://127.0.0.1:5760",
        "4=serial:///dev/ttyUSB0:57600",
    )
    assert (res.exit_code, res.stderr) == (0, "")
    assert seen == [
        {
            1: "udpin://:14540",
            2: "udpout://10.0.0.2:14541",
            3: "tcpout://127.0.0.1:5760",
            4: "serial:///dev/ttyUSB0:57600",
        }
    ]


def test_bad_gcs_forward_is_bad_input_before_anything_flies(tmp_path, nothing_flown):
    argv = ["fly", str(MISSIONS / "diamond.yaml"), "--quiet", "--out", str(tmp_path / "out")]
    res = CliRunner().invoke(cli, [*argv, "--gcs-forward", "udp:14550"])
    message = "--gcs-forward 'udp:14550': bad connection string 'udp:14550': expected HOST:PORT"
    assert (res.exit_code, res.stderr) == (2, f"error: {message}\n")
    assert nothing_flown == []
    assert not (tmp_path / "out").exists()


def test_a_gcs_forward_that_cannot_be_opened_leaks_nothing(tmp_path):
    """The forward's port is taken: fly_mission raises, and every file and socket it had
    opened is closed again (nothing was started yet: the forward opens before the stub)."""
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    path = MISSIONS / "diamond.yaml"
    opts = fly_module.FlyOptions(out_dir=tmp_path, gcs_forward=f"udpin:127.0.0.1:{port}", quiet=True)
    fds_before = sorted(os.listdir("/proc/self/fd"))
    try:
        with pytest.raises(LinkError) as err:
            fly_module.fly_mission(load_mission(path), path, opts)
        fds_after = sorted(os.listdir("/proc/self/fd"))
    finally:
        taken.close()
    assert str(err.value) == f"cannot bind UDP 127.0.0.1:{port}: [Errno 98] Address already in use"
    assert fds_after == fds_before
    assert (tmp_path / "events.jsonl").read_text() == ""  # created, closed, nothing started
