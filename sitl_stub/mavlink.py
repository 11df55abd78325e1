"""The stub's MAVLink 2 codec: packing, decoding, signature checks with replay protection.

Framing, signature stripping and the signing key are the shared ``offboard.protocol`` ones
(``split_datagram``, ``strip_signature``, ``key_from_passphrase`` are importable from here).

No sockets: bytes in, decoded pymavlink messages (or a rejection reason) out; messages in, wire
bytes (signed when a key is set) plus the unsigned form for the tlog out. pymavlink's parser is
used only to decode one framed packet at a time; signatures are checked by the shared
``offboard.protocol.signing.StreamVerifier`` (HMAC before the replay check, so a forged packet
cannot poison a stream's timestamp), the same check the controller uses.
"""

from __future__ import annotations

from offboard.protocol import framing, signing
from offboard.protocol.dialect import COMMON_MESSAGE_IDS
from offboard.protocol.dialect import mavlink as mavlink2
from offboard.protocol.framing import IFLAG_SIGNED
from offboard.protocol.framing import Framed as Framed
from offboard.protocol.framing import split_datagram as split_datagram
from offboard.protocol.framing import strip_signature as strip_signature
from offboard.protocol.signing import key_from_passphrase as key_from_passphrase

ARDUPILOT_MESSAGE_IDS: frozenset[int] = frozenset(mavlink2.mavlink_map)
REPLAY_NEW_STREAM_SLACK = signing.NEW_STREAM_SLACK  # 1 minute in 10 us units


class Codec:
    """Packs outgoing messages as (system, component) and decodes incoming packets."""

    def __init__(
        self,
        system: int = 1,
        component: int = 1,
        key: bytes | None = None,
        link_id: int = 0,
        known_ids: frozenset[int] = COMMON_MESSAGE_IDS,
    ) -> None:
        self.key = key
        self.known_ids = known_ids  # others are rejected as 'unknown_message' (PX4: common)
        self._tx = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
        self._rx = mavlink2.MAVLink(None)
        self.verifier: signing.StreamVerifier | None = None
        if key is not None:
            self.verifier = signing.StreamVerifier(
                key, clock=lambda: max(signing.timestamp_now(), int(self._tx.signing.timestamp))
            )
            self._tx.signing.secret_key = key
            self._tx.signing.sign_outgoing = True
            self._tx.signing.link_id = link_id
            self._tx.signing.timestamp = signing.timestamp_now()

    def pack(self, msg: mavlink2.MAVLink_message) -> tuple[bytes, bytes]:
        """-> (wire bytes, unsigned bytes for the records)."""
        if self.key is not None:  # keep the signing clock near the wall clock, monotonic
            s = self._tx.signing
            s.timestamp = max(s.timestamp, signing.timestamp_now())
        wire = bytes(msg.pack(self._tx))
        return wire, (strip_signature(wire) if self.key is not None else wire)

    def signature_ok(self, packet: bytes) -> bool:
        """HMAC check only (no replay state): for peeking at a packet before it is processed."""
        if self.key is None:
            return True
        if not framing.is_signed(packet):
            return False
        return signing.signature_matches(self.key, packet)

    def decode(self, packet: bytes) -> tuple[mavlink2.MAVLink_message | None, str | None]:
        """A framed packet -> (message, None) or (None, reason). Never raises."""
        try:
            _, msg_id, src_sys, src_comp, iflags = framing.header(packet)
            if iflags & ~IFLAG_SIGNED:
                return None, "bad_header"
            if msg_id not in self.known_ids:  # a PX4 vehicle knows the common set only
                return None, "unknown_message"
            try:
                msg = self._rx.decode(bytearray(packet))
            except mavlink2.MAVError as exc:
                text = str(exc)
                return None, ("bad_crc" if "CRC" in text else "bad_packet")
            if self.key is not None:
                reason = self._check_signature(packet, src_sys, src_comp)
                if reason is not None:
                    return None, reason
            return msg, None
        except Exception:  # a decoder bug must not take the vehicle down
            return None, "decode_error"

    def _check_signature(self, packet: bytes, src_sys: int, src_comp: int) -> str | None:
        """None when accepted, else the rejection reason ('unsigned', 'bad_signature',
        'replayed': a replay, reordered, or a new stream more than a minute old)."""
        assert self.verifier is not None
        verdict = self.verifier.check(packet, src_sys, src_comp)
        if verdict is signing.Verdict.OK:
            s = self._tx.signing
            s.timestamp = max(s.timestamp, signing.timestamp(packet))
            return None
        return "replayed" if verdict is signing.Verdict.TOO_OLD else verdict.value
