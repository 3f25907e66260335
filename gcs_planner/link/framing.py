"""MAVLink frame extraction that resynchronises byte by byte after garbage or a bad CRC.

pymavlink's own parser, on a false start marker, swallows a whole claimed frame length (and the
real frames inside it). Here a candidate frame that fails its CRC, or whose message id is not in
the dialect (so its CRC cannot be checked), costs only its first byte; decoding is pymavlink's.
"""

from __future__ import annotations

import hashlib
import hmac
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_V1, _V2 = mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_MAX_BUFFER = 1 << 16
NEW_STREAM_MAX_AGE_S = 60
"""A new signed stream is accepted if its timestamp is at most this far behind ours."""


class SigningCodec(mavlink.MAVLink):
    """pymavlink's codec with the signature checked before the stream's timestamp is kept:
    pymavlink keeps it first, so one forged frame with a far-future timestamp made every later
    genuine frame of that (link, system, component) stream look like a replay. (The stub has
    the same fix in sitl_stub.transport: it imports nothing from gcs_planner.)"""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()
        if not hmac.compare_digest(digest[:6], bytes(msgbuf[-6:])):
            return False
        low, high = struct.unpack("<IH", msgbuf[-12:-6])
        timestamp = low + (high << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # a replay
        if last is None and timestamp + NEW_STREAM_MAX_AGE_S * 100_000 < signing.timestamp:
            return False  # a new stream must be recent
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


def _crc_ok(frame: bytearray, signature_len: int, crc_extra: int) -> bool:
    end = len(frame) - 2 - signature_len
    crc = mavlink.x25crc(frame[1:end])
    crc.accumulate(bytes((crc_extra,)))
    return crc.crc == struct.unpack_from("<H", frame, end)[0]


class FrameParser:
    """Feed received bytes, get decoded messages. Counters say what was thrown away."""

    def __init__(self, codec: mavlink.MAVLink) -> None:
        self.codec = codec
        self.messages = 0
        self.skipped_bytes = 0
        """Bytes discarded while looking for a valid frame (garbage, bad CRC, unknown ids)."""
        self.rejected_frames = 0
        """Frames with a good CRC that the codec refused (bad signature when signing is on)."""
        self._buf = bytearray()

    def feed(self, data: bytes, datagram: bool = False) -> list[mavlink.MAVLink_message]:
        """Decode what `data` completes. `datagram`: data is one whole UDP datagram; MAVLink never
        splits a frame across datagrams, so an unfinished candidate there is garbage, not a wait."""
        buf = self._buf
        buf += data
        out: list[mavlink.MAVLink_message] = []
        pos = 0
        n = len(buf)
        while pos < n:
            start = _next_marker(buf, pos)
            if start < 0:
                self.skipped_bytes += n - pos
                pos = n
                break
            self.skipped_bytes += start - pos
            pos = start
            frame_len, msg_id, signature_len = _frame_shape(buf, pos, n)
            if frame_len > n - pos:  # incomplete (or not a frame at all: flags unknown)
                if not datagram and frame_len != _NOT_A_FRAME:
                    break
                self.skipped_bytes += 1
                pos += 1
                continue
            kind = mavlink.mavlink_map.get(msg_id)
            frame = buf[pos : pos + frame_len]
            if kind is None or not _crc_ok(frame, signature_len, kind.crc_extra):
                self.skipped_bytes += 1
                pos += 1
                continue
            pos += frame_len
            try:
                msg = self.codec.decode(frame)
            except mavlink.MAVError:
                self.rejected_frames += 1
                continue
            self.messages += 1
            out.append(msg)
        del buf[:pos]
        if len(buf) > _MAX_BUFFER:  # cannot happen with valid lengths; bound memory anyway
            self.skipped_bytes += len(buf)
            buf.clear()
        return out


_NOT_A_FRAME = 1 << 30


def _next_marker(buf: bytearray, pos: int) -> int:
    v1 = buf.find(_V1, pos)
    v2 = buf.find(_V2, pos)
    if v1 < 0 or (0 <= v2 < v1):
        return v2
    return v1


def _frame_shape(buf: bytearray, pos: int, n: int) -> tuple[int, int, int]:
    """(frame length, message id, signature length) of the frame starting at pos;
    the length is larger than what is buffered when the header is not complete yet."""
    if buf[pos] == _V2:
        if n - pos < 10:
            return 10, -1, 0
        flags = buf[pos + 2]
        if flags & ~_SIGNED:
            return _NOT_A_FRAME, -1, 0
        signature_len = _SIGNATURE_LEN if flags & _SIGNED else 0
        msg_id = buf[pos + 7] | (buf[pos + 8] << 8) | (buf[pos + 9] << 16)
        return 10 + buf[pos + 1] + 2 + signature_len, msg_id, signature_len
    if n - pos < 6:
        return 6, -1, 0
    return 6 + buf[pos + 1] + 2, buf[pos + 5], 0
