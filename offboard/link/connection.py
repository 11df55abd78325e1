"""The thin adapter that owns a pymavlink connection: open, receive, send, sign, log.

Accepts the URLs of ``offboard.protocol.url`` (the grammar ``sitl-stub`` shares): pymavlink
strings (``udpin:0.0.0.0:14540``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/ttyACM0`` or
``/dev/ttyUSB0,57600``), MAVSDK-style URLs (``udpin://0.0.0.0:14540``, ``udp://:14540``,
``udpout://HOST:PORT``, ``tcp://HOST:PORT``, ``serial:///dev/ttyUSB0:57600``) and bare
``HOST:PORT``. A serial device without pyserial installed is a one-line error naming
``pip install -e ".[serial]"``. Every packet received or sent goes to the tlog writer, if any.

Signing: signatures are checked by ``offboard.protocol.signing.StreamVerifier`` (HMAC before
the stream's timestamp, so a forged packet cannot poison a stream), not by pymavlink's
``check_signature``, whatever pymavlink version is installed; a rejected signed packet comes
back as BAD_DATA whose reason names the verdict ("Invalid signature (bad_signature)", ...).

udpin: we read the socket ourselves, one datagram at a time, so each packet is known with its
sender, and we send through ``offboard.link.peers.PeerTable``: once the vehicle (the
``vehicle`` callback's sysid/compid) has sent a genuine packet, our stream goes to its address
only; it is followed if it moves (one warning through ``on_warning``).
"""

from __future__ import annotations

import select
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from offboard.link import convert
from offboard.link.peers import Address, PeerTable
from offboard.protocol import framing, signing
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


def install_verifier(mav: Any, key: bytes) -> signing.StreamVerifier:
    """Make a pymavlink ``MAVLink`` object check signatures with our ``StreamVerifier``.

    pymavlink (2.4.50 at least) stores a stream's timestamp before it checks the signature, so
    one forged packet with timestamp 2^48 - 1 makes every genuine one after it "old". The
    instance's ``check_signature`` is replaced (``decode`` calls it for every signed packet
    when a key is set); an accepted timestamp also advances what we sign with, as the spec says.
    """
    verifier = signing.StreamVerifier(
        key, clock=lambda: max(signing.timestamp_now(), int(mav.signing.timestamp))
    )

    def check_signature(msgbuf: bytearray, src_sys: int, src_comp: int) -> bool:
        if verifier.check(msgbuf, src_sys, src_comp) is not signing.Verdict.OK:
            return False
        mav.signing.timestamp = max(int(mav.signing.timestamp), signing.timestamp(msgbuf))
        return True

    mav.check_signature = check_signature
    return verifier


def _is_udpin(conn: Any) -> bool:
    return bool(getattr(conn, "udp_server", False)) and hasattr(conn, "port")


class _PeerWriter:
    """What pymavlink's ``MAVLink.send`` writes to on a udpin link: the peer table's targets."""

    def __init__(self, sock: Any, peers: PeerTable, before_send: Callable[[], None]) -> None:
        self.sock = sock
        self.peers = peers
        self.before_send = before_send

    def write(self, buf: bytes | bytearray) -> None:
        self.before_send()
        for addr in self.peers.targets(time.monotonic()):
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                pass  # UDP: nobody listening (ICMP refused) or a full buffer; the packet is lost


class Connection:
    """A pymavlink connection with our identity, optional signing and a tlog."""

    def __init__(
        self,
        url: str,
        key: bytes | None = None,
        tlog: TlogWriter | None = None,
        source_system: int = convert.OWN_SYSTEM_ID,
        source_component: int = convert.OWN_COMPONENT_ID,
        vehicle: Callable[[], Any] | None = None,
        on_warning: Callable[[str], None] | None = None,
    ) -> None:
        """vehicle: who the vehicle is now (an object with system_id and component_id, or None
        while unknown), for udpin's peer binding; on_warning: one-line warnings (the vehicle
        moved to another address)."""
        from pymavlink import mavutil

        self.url = normalize_url(url)
        _check_serial_support(self.url)
        self.tlog = tlog
        self.sent = 0
        self.received = 0
        self.vehicle = vehicle
        self.on_warning = on_warning
        self.verifier: signing.StreamVerifier | None = None
        self.peers: PeerTable | None = None
        self._pending: deque[Any] = deque()
        self._move_warned = False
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
            self.verifier = install_verifier(self.conn.mav, key)
        if _is_udpin(self.conn):
            self.peers = PeerTable()
            self.conn.mav.file = _PeerWriter(self.conn.port, self.peers, self._bind_vehicle)

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def wait(self, timeout_s: float) -> None:
        """Sleep until data may be there or timeout_s passes (the tlog is flushed when due)."""
        if self.tlog is not None:
            self.tlog.poll()
        if self._pending:
            return  # decoded messages of the last datagram are waiting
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
            msg = self._receive_udpin() if self.peers is not None else self.conn.recv_msg()
        except ConnectionError:
            return None  # e.g. udpout to a port nobody listens on yet (ICMP refused)
        except OSError as exc:
            raise LinkError(f"link {self.url} failed: {exc.strerror or exc}") from None
        if msg is None:
            return None
        if msg.get_type() == "BAD_DATA":
            self._name_signature_verdict(msg)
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

    # --- udpin: one datagram at a time, its sender known -------------------------------------

    def _receive_udpin(self) -> Any | None:
        if self._pending:
            return self._pending.popleft()
        assert self.peers is not None
        try:
            data, addr = self.conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        msgs = self._decode_datagram(data)
        sources = [
            (m.get_srcSystem(), m.get_srcComponent()) for m in msgs if m.get_type() != "BAD_DATA"
        ]
        old = self.peers.heard((str(addr[0]), int(addr[1])), sources, time.monotonic())
        if old is not None:
            self._moved(old)
        self._bind_vehicle()
        self._pending.extend(msgs)
        return self._pending.popleft() if self._pending else None

    def _decode_datagram(self, data: bytes) -> list[Any]:
        """Every packet of one datagram, decoded (BAD_DATA for what does not decode)."""
        mav = self.conn.mav
        out: list[Any] = []
        for piece in framing.split_datagram(data):
            buf = bytearray(piece.data)
            if piece.reason is not None:
                out.append(mavlink.MAVLink_bad_data(buf, f"Bad prefix ({piece.reason})"))
                continue
            try:
                out.append(mav.decode(buf))
            except Exception as exc:  # MAVError, or a decoder bug: counted, never fatal
                out.append(mavlink.MAVLink_bad_data(buf, str(exc)))
        return out

    def _bind_vehicle(self) -> None:
        """Once the vehicle is known and has sent a genuine packet, send to it only."""
        if self.peers is None or self.peers.vehicle is not None or self.vehicle is None:
            return
        v = self.vehicle()
        if v is not None:
            self.peers.bind((int(v.system_id), int(v.component_id)))

    def _moved(self, old: Address) -> None:
        if self._move_warned or self.on_warning is None or self.peers is None:
            return
        self._move_warned = True
        new = self.peers.vehicle
        assert new is not None
        self.on_warning(
            f"the vehicle now sends from udp {new[0]}:{new[1]} (was {old[0]}:{old[1]}): "
            "following it (said once)"
        )

    def _name_signature_verdict(self, msg: Any) -> None:
        """'Invalid signature' of a signed packet: say which rule rejected it."""
        reason = str(getattr(msg, "reason", ""))
        v = self.verifier
        if v is None or v.last is None or reason != "Invalid signature":
            return
        if signing.is_signed(bytes(msg.get_msgbuf())):
            msg.reason = f"Invalid signature ({v.last.value})"

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass
