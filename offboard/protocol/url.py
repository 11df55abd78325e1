"""The one connection-URL grammar of ``offboard fly`` and ``sitl-stub``.

Accepted forms (``parse``):

- pymavlink: ``udpin:HOST:PORT`` (listen), ``udp:HOST:PORT`` (listen), ``udpout:HOST:PORT``
  (send there), ``udpbcast:HOST:PORT``, ``tcp:HOST:PORT`` (connect), ``tcpin:HOST:PORT``
  (listen), ``/dev/ttyX`` or ``/dev/ttyX,BAUD`` and ``COMn[,BAUD]`` (serial);
- MAVSDK: ``udp://[HOST]:PORT`` and ``udpin://[HOST]:PORT`` (listen), ``udpout://HOST:PORT``,
  ``tcp://HOST:PORT`` (connect), ``tcpin://[HOST]:PORT`` (listen),
  ``serial:///dev/ttyX[:BAUD]``;
- bare ``HOST:PORT``: listen, as pymavlink reads it.

An empty listening host is 0.0.0.0, an empty sending host 127.0.0.1. Ports are 0..65535; 0
(any free port) only where the program listens. ``Endpoint.pymavlink`` is the pymavlink
connection string of the result (what ``offboard fly`` opens); ``sitl-stub`` uses ``kind``,
``host`` and ``port`` (it speaks UDP only). Errors are ``UrlError`` with a one-line message.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

UDP_IN = "udpin"
UDP_OUT = "udpout"
UDP_BCAST = "udpbcast"
TCP_OUT = "tcp"
TCP_IN = "tcpin"
SERIAL = "serial"
LISTENING = frozenset({UDP_IN, TCP_IN})

EXAMPLES = (
    "udpin:0.0.0.0:14540, udpout:127.0.0.1:14580, tcp:127.0.0.1:5760, /dev/ttyACM0,57600, "
    "udp://:14540 or serial:///dev/ttyUSB0:57600"
)

_PORT = r"(\d{1,5})"
_HOST = r"([^:/,]*)"
_MAVSDK_SCHEMES = {"udp": UDP_IN, "udpin": UDP_IN, "udpout": UDP_OUT, "tcp": TCP_OUT}
_MAVSDK_SCHEMES["tcpin"] = TCP_IN
_PYMAVLINK_SCHEMES = {
    "udp": UDP_IN,
    "udpin": UDP_IN,
    "udpout": UDP_OUT,
    "udpbcast": UDP_BCAST,
    "tcp": TCP_OUT,
    "tcpin": TCP_IN,
}


_SCHEME_WORDS = frozenset({*_MAVSDK_SCHEMES, *_PYMAVLINK_SCHEMES, SERIAL})


class UrlError(ValueError):
    """A connection URL that does not follow the grammar (one-line message)."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL.

    kind: one of UDP_IN, UDP_OUT, UDP_BCAST, TCP_OUT, TCP_IN, SERIAL. host/port for the network
    kinds (port 0: any free port, listening only); device/baud for SERIAL (baud None: default).
    """

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int | None = None

    @property
    def is_serial(self) -> bool:
        return self.kind == SERIAL

    @property
    def pymavlink(self) -> str:
        """The pymavlink connection string, e.g. 'udpin:0.0.0.0:14540', '/dev/ttyUSB0,57600'."""
        if self.kind == SERIAL:
            return self.device if self.baud is None else f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def _network(kind: str, host: str, port_text: str, url: str) -> Endpoint:
    port = int(port_text)
    if port > 65535 or (port == 0 and kind not in LISTENING):
        raise UrlError(f"port {port} in {url!r} is out of range 1..65535")
    if not host:
        host = "0.0.0.0" if kind in LISTENING else "127.0.0.1"
    return Endpoint(kind, host, port)


def parse(url: str) -> Endpoint:
    """A connection URL (any form above) -> Endpoint; UrlError if it is not one."""
    u = url.strip()
    if not u:
        raise UrlError("empty connection URL")
    m = re.fullmatch(r"([a-z]+)://" + _HOST + ":" + _PORT, u)
    if m and m.group(1) in _MAVSDK_SCHEMES:
        return _network(_MAVSDK_SCHEMES[m.group(1)], m.group(2), m.group(3), url)
    m = re.fullmatch(r"serial://(/[^:,]+|COM\d+)(?::(\d+))?", u)
    if m:
        return Endpoint(SERIAL, device=m.group(1), baud=_baud(m.group(2), url))
    m = re.fullmatch(r"([a-z]+):" + _HOST + ":" + _PORT, u)
    if m and m.group(1) in _PYMAVLINK_SCHEMES:
        return _network(_PYMAVLINK_SCHEMES[m.group(1)], m.group(2), m.group(3), url)
    m = re.fullmatch(r"(/[^,:]+|COM\d+)(?:,(\d+))?", u)
    if m:
        return Endpoint(SERIAL, device=m.group(1), baud=_baud(m.group(2), url))
    m = re.fullmatch(r"([A-Za-z0-9_.-]+):" + _PORT, u)
    if m and m.group(1) not in _SCHEME_WORDS:
        return _network(UDP_IN, m.group(1), m.group(2), url)
    raise UrlError(f"cannot read the connection URL {url!r}: use e.g. {EXAMPLES}")


def _baud(text: str | None, url: str) -> int | None:
    if text is None:
        return None
    baud = int(text)
    if not 50 <= baud <= 20_000_000:
        raise UrlError(f"baud rate {baud} in {url!r} is out of range 50..20000000")
    return baud
