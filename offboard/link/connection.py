"""The thin adapter that owns a pymavlink connection: open, receive, send, sign, log.

Accepts the URLs of ``offboard.protocol.url`` (the grammar ``sitl-stub`` shares): pymavlink
strings (``udpin:0.0.0.0:14540``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/ttyACM0`` or
``/dev/ttyUSB0,57600``), MAVSDK-style URLs (``udpin://0.0.0.0:14540``, ``udp://:14540``,
``udpout://HOST:PORT``, ``tcp://HOST:PORT``, ``serial:///dev/ttyUSB0:57600``) and bare
``HOST:PORT``. A serial device without pyserial installed is a one-line error naming
``pip install -e ".[serial]"``. Every packet received or sent goes to the tlog writer, if any.
"""

from __future__ import annotations

import select
import time
from pathlib import Path
from typing import Any

from offboard.link import convert
from offboard.protocol import signing
from offboard.protocol import url as url_grammar
from offboard.protocol.dialect import mavlink
from offboard.protocol.tlog import TlogWriter


class LinkError(Exception):
    """A connection that cannot be opened or used; the message is one line for the user."""


SERIAL_HINT = 'serial links need pyserial: pip install -e ".[serial]"'


def normalize_url(url: str) -> str:
    """A pymavlink connection string for any URL of ``offboard.protocol.url``; LinkError if bad."""
    try:
        return url_grammar.parse(url).pymavlink
    except url_grammar.UrlError as exc:
        raise LinkError(str(exc)) from None


def _check_serial_support(url: str) -> None:
    """LinkError with the install hint when url is a serial device and pyserial is missing."""
    if not url_grammar.parse(url).is_serial:
        return
    try:
        import serial  # noqa: F401
    except ImportError:
        raise LinkError(f"cannot open {url}: {SERIAL_HINT}") from None


def signing_key(key_file: str | None, passphrase: str | None) -> bytes | None:
    """The 32-byte MAVLink 2 signing secret from a key file (32 raw bytes) or a passphrase.

    The passphrase's key is its SHA-256, as MAVProxy derives it. LinkError on a bad file.
    """
    if key_file and passphrase:
        raise LinkError("give --signing-key or --signing-passphrase, not both")
    if passphrase is not None:
        if not passphrase:
            raise LinkError("--signing-passphrase is empty")
        return signing.key_from_passphrase(passphrase)
    if key_file:
        try:
            key = Path(key_file).read_bytes()
        except OSError as exc:
            raise LinkError(f"cannot read the signing key {key_file}: {exc.strerror}") from None
        if len(key) != signing.KEY_LEN:
            raise LinkError(
                f"the signing key {key_file} must hold exactly 32 raw bytes, it has {len(key)}"
            )
        return key
    return None


def use_mavlink2(conn: Any) -> None:
    """Make a pymavlink ``mavfile`` speak MAVLink 2 (our v20 dialect), whatever MAVLINK20 says.

    mavutil picks its wire protocol from the MAVLINK20 environment variable and, on a v1 link,
    switches to v2 on the first 0xFD packet by setting that variable for the whole process.
    Giving the connection a v2 parser/packer, a "2.0" WIRE_PROTOCOL_VERSION and first_byte
    False leaves the environment alone.
    """
    old = conn.mav
    mav = mavlink.MAVLink(conn, srcSystem=conn.source_system, srcComponent=conn.source_component)
    mav.robust_parsing = True
    mav.callback, mav.callback_args, mav.callback_kwargs = (
        old.callback,
        old.callback_args,
        old.callback_kwargs,
    )
    mav.send_callback, mav.send_callback_args, mav.send_callback_kwargs = (
        old.send_callback,
        old.send_callback_args,
        old.send_callback_kwargs,
    )
    conn.mav = mav
    conn.WIRE_PROTOCOL_VERSION = mavlink.WIRE_PROTOCOL_VERSION
    conn.first_byte = False


class Connection:
    """A pymavlink connection with our identity, optional signing and a tlog."""

    def __init__(
        self,
        url: str,
        key: bytes | None = None,
        tlog: TlogWriter | None = None,
        source_system: int = convert.OWN_SYSTEM_ID,
        source_component: int = convert.OWN_COMPONENT_ID,
    ) -> None:
        from pymavlink import mavutil

        self.url = normalize_url(url)
        _check_serial_support(self.url)
        self.tlog = tlog
        self.sent = 0
        self.received = 0
        try:
            self.conn = mavutil.mavlink_connection(
                self.url,
                source_system=source_system,
                source_component=source_component,
                autoreconnect=False,
            )
        except OSError as exc:
            raise LinkError(f"cannot open {self.url}: {exc.strerror or exc}") from None
        except Exception as exc:
            raise LinkError(f"cannot open {self.url}: {exc}") from None
        use_mavlink2(self.conn)
        if key is not None:
            # sign what we send; accept only correctly signed packets
            self.conn.setup_signing(
                key,
                sign_outgoing=True,
                allow_unsigned_callback=None,
                initial_timestamp=None,
                link_id=0,
            )

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def wait(self, timeout_s: float) -> None:
        """Sleep until data may be there or timeout_s passes."""
        fd = self.fileno()
        if fd is None:
            time.sleep(max(0.0, min(timeout_s, 0.005)))
            return
        try:
            select.select([fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            time.sleep(max(0.0, min(timeout_s, 0.005)))

    def receive(self) -> Any | None:
        """The next decoded message (BAD_DATA included, for counting), or None."""
        try:
            msg = self.conn.recv_msg()
        except ConnectionError:
            return None  # e.g. udpout to a port nobody listens on yet (ICMP refused)
        except OSError as exc:
            raise LinkError(f"link {self.url} failed: {exc.strerror or exc}") from None
        if msg is None:
            return None
        self.received += 1
        if self.tlog is not None and msg.get_type() != "BAD_DATA":
            self.tlog.write(msg.get_msgbuf())
        return msg

    def send(self, msg: Any) -> None:
        """Pack (sign) and send one message; it goes to the tlog as sent."""
        try:
            self.conn.mav.send(msg)
        except ConnectionError:
            pass  # nobody listening (yet); the packet is still logged as sent
        except OSError as exc:
            raise LinkError(f"link {self.url} failed: {exc.strerror or exc}") from None
        self.sent += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass
