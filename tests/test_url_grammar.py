"""One URL grammar (offboard.protocol.url), one table, both programs' parsers.

Every row says what the URL means; ``offboard fly``'s ``normalize_url`` must give its pymavlink
string and ``sitl-stub``'s ``parse_connect`` its (kind, host, port), or refuse it (TCP and
serial: the stub speaks UDP only). Both command lines turn a bad URL into one line and exit 2.
"""

from __future__ import annotations

import builtins

import cli_helpers
import pytest

from offboard.link.connection import SERIAL_HINT, Connection, LinkError, normalize_url
from offboard.protocol import url as grammar
from sitl_stub.endpoint import ConnectError, parse_connect

# url, pymavlink string (fly), stub (kind, host, port) or None when the stub refuses it
GOOD = [
    # pymavlink forms
    ("udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", ("udpin", "127.0.0.1", 0)),
    ("udp:0.0.0.0:14550", "udpin:0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
    ("udp::14550", "udpin:0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
    ("udpout:127.0.0.1:14580", "udpout:127.0.0.1:14580", ("udpout", "127.0.0.1", 14580)),
    ("udpout:localhost:14550", "udpout:localhost:14550", ("udpout", "localhost", 14550)),
    ("udpbcast:192.168.1.255:14550", "udpbcast:192.168.1.255:14550", None),
    ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760", None),
    ("tcp:localhost:5760", "tcp:localhost:5760", None),
    ("tcpin:0.0.0.0:5760", "tcpin:0.0.0.0:5760", None),
    ("/dev/ttyACM0", "/dev/ttyACM0", None),
    ("/dev/ttyUSB0,921600", "/dev/ttyUSB0,921600", None),
    ("COM3,57600", "COM3,57600", None),
    # MAVSDK forms
    ("udp://:14540", "udpin:0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("udp://127.0.0.1:14541", "udpin:127.0.0.1:14541", ("udpin", "127.0.0.1", 14541)),
    ("udpin://0.0.0.0:14540", "udpin:0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("udpout://127.0.0.1:14580", "udpout:127.0.0.1:14580", ("udpout", "127.0.0.1", 14580)),
    ("udpout://:14580", "udpout:127.0.0.1:14580", ("udpout", "127.0.0.1", 14580)),
    ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760", None),
    ("tcpin://:5760", "tcpin:0.0.0.0:5760", None),
    ("serial:///dev/ttyUSB0:57600", "/dev/ttyUSB0,57600", None),
    ("serial:///dev/ttyACM0", "/dev/ttyACM0", None),
    # bare HOST:PORT listens, as in pymavlink
    ("127.0.0.1:14540", "udpin:127.0.0.1:14540", ("udpin", "127.0.0.1", 14540)),
    ("localhost:14550", "udpin:localhost:14550", ("udpin", "localhost", 14550)),
    ("  udpin:0.0.0.0:14540 ", "udpin:0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
]

BAD = [
    "",
    "nonsense",
    "http://x",
    "http://host:80",
    "udpin",
    "udpin:1234",
    "udpin:h:x",
    "udp://:port",
    "udpin:0.0.0.0:99999",
    "udpin:h:70000",
    "udpout:h:0",
    "udpout://h:0",
    "tcp:h:0",
    "serial://dev/ttyUSB0",
    "/dev/ttyUSB0,fast",
    "/dev/ttyUSB0,10",
]


@pytest.mark.parametrize(("url", "pymavlink", "stub"), GOOD)
def test_one_grammar_for_both_programs(url: str, pymavlink: str, stub: tuple | None) -> None:
    assert grammar.parse(url).pymavlink == pymavlink
    assert normalize_url(url) == pymavlink
    if stub is None:
        with pytest.raises(ConnectError, match="UDP only"):
            parse_connect(url)
    else:
        assert parse_connect(url) == stub


@pytest.mark.parametrize("url", BAD)
def test_bad_urls_are_refused_by_both_with_one_line(url: str) -> None:
    with pytest.raises(grammar.UrlError) as a:
        grammar.parse(url)
    with pytest.raises(LinkError) as b:
        normalize_url(url)
    with pytest.raises(ConnectError) as c:
        parse_connect(url)
    assert str(a.value) == str(b.value) == str(c.value)
    assert "\n" not in str(a.value)


@pytest.mark.parametrize("url", ["nonsense", "udpin:0.0.0.0:99999", "tcp:127.0.0.1:5760"])
def test_both_command_lines_print_one_line_and_exit_2(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    programs = (
        (cli_helpers.sitl_stub, ["--connect", url, "--duration", "0.1"]),
        (cli_helpers.offboard, ["fly", "--connect", url, "--target", "1,0,-1"]),
    )
    for run, argv in programs:
        if "tcp:" in url and run is cli_helpers.offboard:
            continue  # fly opens TCP: not a usage error
        r = run(capsys, *argv)
        assert r.returncode == 2, (argv, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "error" in lines[0], r.stderr


def test_serial_without_pyserial_names_the_install_command(monkeypatch) -> None:
    real_import = builtins.__import__

    def no_serial(name, *args, **kwargs):
        if name == "serial" or name.startswith("serial."):
            raise ImportError("No module named 'serial'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_serial)
    with pytest.raises(LinkError) as exc:
        Connection("serial:///dev/ttyUSB0:57600")
    assert 'pip install -e ".[serial]"' in str(exc.value) and SERIAL_HINT in str(exc.value)
    assert "\n" not in str(exc.value)


def test_serial_with_pyserial_opens_a_pseudo_terminal() -> None:
    pytest.importorskip("serial")
    import os
    import pty

    master, slave = pty.openpty()
    try:
        conn = Connection(f"{os.ttyname(slave)},57600")
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        conn.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
        data = os.read(master, 64)
        assert data[0] == 0xFD and data[7] == 0  # a MAVLink 2 HEARTBEAT went out
        conn.close()
    finally:
        os.close(master)
        os.close(slave)
