"""link: connection strings, UDP on 127.0.0.1, the deterministic in-memory pair."""

from __future__ import annotations

import pytest

from gcs_formation.errors import LinkError
from gcs_formation.mavlink.link import (
    ConnectionSpec,
    ManualClock,
    UdpLink,
    memory_link_pair,
    open_link,
    parse_connection_string,
)

ACCEPTED = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:DEVICE:BAUD or DEVICE,BAUD "
    "(MAVSDK-style: udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT, serial://DEVICE:BAUD)"
)


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("udpin:127.0.0.1:14550", ConnectionSpec("udpin", "127.0.0.1", 14550)),
        ("udpin::14550", ConnectionSpec("udpin", "127.0.0.1", 14550)),
        ("udp:0.0.0.0:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udpout:10.0.0.2:14555", ConnectionSpec("udpout", "10.0.0.2", 14555)),
        ("tcp:127.0.0.1:5760", ConnectionSpec("tcp", "127.0.0.1", 5760)),
        ("/dev/ttyUSB0,57600", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=57600)),
        ("serial:/dev/ttyACM0:115200", ConnectionSpec("serial", device="/dev/ttyACM0", baud=115200)),
        ("udpin:127.0.0.1:0", ConnectionSpec("udpin", "127.0.0.1", 0)),
    ],
)
def test_parse_connection_strings(text, spec):
    assert parse_connection_string(text) == spec


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("udpin://0.0.0.0:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udpin://:14540", ConnectionSpec("udpin", "127.0.0.1", 14540)),
        ("udpin://127.0.0.1:0", ConnectionSpec("udpin", "127.0.0.1", 0)),
        ("udp://:14540", ConnectionSpec("udpin", "127.0.0.1", 14540)),  # MAVSDK 1.x listens
        ("UDP://192.168.1.5:14550", ConnectionSpec("udpin", "192.168.1.5", 14550)),
        ("udpout://10.0.0.2:14580", ConnectionSpec("udpout", "10.0.0.2", 14580)),
        ("udpout://:14580", ConnectionSpec("udpout", "127.0.0.1", 14580)),
        ("tcpout://127.0.0.1:5760", ConnectionSpec("tcp", "127.0.0.1", 5760)),
        ("tcp://localhost:5762", ConnectionSpec("tcp", "localhost", 5762)),
        ("serial:///dev/ttyUSB0:57600", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=57600)),
        ("serial://COM3:115200", ConnectionSpec("serial", device="COM3", baud=115200)),
    ],
)
def test_parse_mavsdk_urls(text, spec):
    assert parse_connection_string(text) == spec


def test_mavsdk_urls_open_the_same_links_as_mavproxy_strings():
    assert parse_connection_string("udpin://:14540") == parse_connection_string("udpin::14540")
    assert parse_connection_string("udp://:14540") == parse_connection_string("udp::14540")
    assert parse_connection_string("tcpout://h:5760") == parse_connection_string("tcp:h:5760")
    assert str(parse_connection_string("udpout://10.0.0.2:14580")) == "udpout:10.0.0.2:14580"


@pytest.mark.parametrize("text", ["udpin:localhost", "udp:1.2.3.4:99999", "bogus", "tcp:h:p"])
def test_bad_connection_strings_raise_link_error(text):
    with pytest.raises(LinkError):
        parse_connection_string(text)


@pytest.mark.parametrize(
    "text",
    [
        "http://x",
        "tcpin://:5760",
        "udp://host",
        "udpin://",
        "udpout://h:p",
        "udpin://a:b:14540",
        "udpin:///tmp/x:14540",
        "serial://",
        "serial:///dev/ttyUSB0",
        "file:///dev/ttyUSB0:57600",
        "bogus",
        "",
    ],
)
def test_unknown_forms_list_the_accepted_ones(text):
    with pytest.raises(LinkError) as err:
        parse_connection_string(text)
    assert str(err.value) == f"bad connection string {text!r}: {ACCEPTED}"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("udpout://10.0.0.2:0", "port 0 is not in 1..65535"),
        ("udpout:10.0.0.2:0", "port 0 is not in 1..65535"),
        ("tcpout://127.0.0.1:0", "port 0 is not in 1..65535"),
        ("tcp:127.0.0.1:65536", "port 65536 is not in 1..65535"),
        ("udpin://:65536", "port 65536 is not in 0..65535"),
        ("udp:1.2.3.4:99999", "port 99999 is not in 0..65535"),
        ("udpin:h:x", "expected HOST:PORT"),
        ("serial:/dev/ttyUSB0", "expected serial:DEVICE:BAUD"),
    ],
)
def test_bad_ports_are_named(text, message):
    with pytest.raises(LinkError) as err:
        parse_connection_string(text)
    assert str(err.value) == f"bad connection string {text!r}: {message}"


@pytest.mark.network
def test_udp_roundtrip_and_learned_remote():
    server = open_link("udpin:127.0.0.1:0")
    assert isinstance(server, UdpLink)
    port = server.local_addr[1]
    client = open_link(f"udpout:127.0.0.1:{port}")
    try:
        assert server.local_addr[0] == "127.0.0.1"
        assert server.rcvbuf_bytes >= 200_000
        client.send(b"ping")
        assert server.wait(2.0)
        [(data, addr)] = server.recv()
        assert data == b"ping" and addr == client.local_addr
        server.send(b"pong")  # udpin answers the last sender
        assert client.wait(2.0)
        assert client.recv()[0][0] == b"pong"
    finally:
        server.close()
        client.close()


@pytest.mark.network
def test_mavsdk_udpin_url_with_empty_host_binds_loopback():
    link = open_link("udpin://:0")
    try:
        assert isinstance(link, UdpLink) and link.local_addr[0] == "127.0.0.1"
    finally:
        link.close()


@pytest.mark.network
def test_udp_recv_is_bounded():
    server = UdpLink()
    client = UdpLink(remote=server.local_addr)
    try:
        for i in range(10):
            client.send(bytes([i]))
        assert server.wait(2.0)
        import time

        time.sleep(0.05)
        assert len(server.recv(4)) == 4
        assert len(server.recv(64)) == 6
    finally:
        server.close()
        client.close()


def test_memory_pair_latency_with_manual_clock():
    clock = ManualClock()
    a, b = memory_link_pair(clock, latency_s=0.1)
    a.send(b"x")
    assert b.recv() == []
    clock.advance(0.05)
    assert b.recv() == []
    clock.advance(0.05)
    assert [d for d, _ in b.recv()] == [b"x"]


def test_memory_pair_loss_is_seeded():
    def run(seed):
        clock = ManualClock()
        a, b = memory_link_pair(clock, loss=0.3, seed=seed)
        for i in range(1000):
            a.send(i.to_bytes(2, "little"))
        return [d for d, _ in b.recv(2000)]

    first = run(5)
    assert first == run(5)
    assert 600 < len(first) < 800
    assert run(6) != first


def test_memory_pair_jitter_reorders_but_delivers_everything():
    clock = ManualClock()
    a, b = memory_link_pair(clock, latency_s=0.01, jitter_s=0.05, seed=2)
    for i in range(200):
        a.send(bytes([i]))
        clock.advance(0.001)
    clock.advance(1.0)
    got = [d[0] for d, _ in b.recv(1000)]
    assert sorted(got) == list(range(200)) and got != list(range(200))


def test_manual_clock_never_goes_back():
    clock = ManualClock(1.0)
    with pytest.raises(ValueError):
        clock.set(0.5)
    with pytest.raises(ValueError):
        clock.advance(-1)
