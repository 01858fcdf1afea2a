"""Hand-rolled protobuf wire codec for the NearestActions hot path.

Why: with the generated classes, turning a response's repeated fields into numpy arrays
goes through one Python object per element; for a batch of 256 x K=25 that is ~0.7 ms,
several times the round trip itself. Packed floats and packed fixed64 keys map straight
onto `np.frombuffer`, so this module reads responses from the raw bytes (and writes
requests straight from a float32 buffer).

Small responses still go through the generated parser, which is faster there.
`parse_raw` is a complete decoder for `adaspace.v1.NearestActionsResponse` per the protobuf
encoding rules (packed or unpacked repeated fields, repeated chunks concatenated, last
scalar wins, unknown fields skipped); tests/test_wire.py checks it against the generated
parser. Any other message goes through the generated classes, and so do these two if
the generated descriptors no longer match the field numbers and types hard-coded here
(checked at import: a proto change then costs speed, never correctness).
"""

from __future__ import annotations

from typing import List, NamedTuple, Optional, Tuple

import numpy as np

from ._proto import action_space_pb2 as pb

__all__ = [
    "NearestRequest",
    "RawNearest",
    "encode_varint",
    "serialize_request",
    "parse_response",
    "parse_generated",
    "parse_raw",
]

_U64_MASK = (1 << 64) - 1
_EMPTY_F32 = np.empty(0, dtype=np.float32)
_EMPTY_U64 = np.empty(0, dtype=np.uint64)


class WireError(ValueError):
    """The bytes are not a well-formed NearestActionsResponse."""


def encode_varint(value: int) -> bytes:
    value &= _U64_MASK
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


class NearestRequest(NamedTuple):
    """A NearestActionsRequest ready to encode. `session_field` is the pre-encoded
    field 1 (tag, length, id bytes), built once per session."""

    session_field: bytes
    proto_actions: np.ndarray  # float32, C-contiguous, B x n
    k: int
    record: bool
    request_id: int

    @staticmethod
    def session_field_for(session_id: str) -> bytes:
        raw = session_id.encode("utf-8")
        return b"\x0a" + encode_varint(len(raw)) + raw


def serialize_request(req) -> bytes:
    """Request serializer for the NearestActions call: a `NearestRequest`, or any
    generated message (used by tests to send deliberately odd requests)."""
    if not isinstance(req, NearestRequest):
        return req.SerializeToString()
    if not REQUEST_PATH_ENABLED:
        return pb.NearestActionsRequest(
            session_id=_session_id_of(req.session_field),
            proto_actions=req.proto_actions.ravel().tolist(),
            k=req.k,
            record=req.record,
            request_id=req.request_id,
        ).SerializeToString()
    parts = [req.session_field]
    coords = req.proto_actions
    if coords.size:
        # Field order and packing as protobuf itself writes them, so the bytes are
        # identical to the generated serializer's (tests/test_wire.py).
        data = coords.astype("<f4", copy=False).tobytes()
        parts.append(b"\x12" + encode_varint(len(data)) + data)
    if req.k:
        parts.append(b"\x18" + encode_varint(req.k))
    parts.append(b"\x20\x01" if req.record else b"\x20\x00")  # `optional`: always present
    if req.request_id:
        parts.append(b"\x28" + encode_varint(req.request_id))
    return b"".join(parts)


def _session_id_of(session_field: bytes) -> str:
    _, pos = _read_varint(session_field, 1, len(session_field))
    return session_field[pos:].decode("utf-8")


def _fields_match(message, expected) -> bool:
    fields = message.DESCRIPTOR.fields_by_name
    return set(fields) == set(expected) and all(
        (fields[name].number, fields[name].type) == want for name, want in expected.items()
    )


def _request_schema_matches() -> bool:
    """Whether NearestActionsRequest still has the field numbers and types that
    serialize_request hard-codes; if not, requests go through the generated class."""
    from google.protobuf.descriptor import FieldDescriptor as F

    return _fields_match(
        pb.NearestActionsRequest,
        {
            "session_id": (1, F.TYPE_STRING),
            "proto_actions": (2, F.TYPE_FLOAT),
            "k": (3, F.TYPE_UINT32),
            "record": (4, F.TYPE_BOOL),
            "request_id": (5, F.TYPE_UINT64),
        },
    )


REQUEST_PATH_ENABLED = _request_schema_matches()


class RawNearest(NamedTuple):
    """A decoded NearestActionsResponse with flat numpy arrays."""

    request_id: int
    version: int
    k: int
    k_truncated: bool
    actions: np.ndarray  # float32, flat B*K*n
    keys: np.ndarray  # uint64, flat B*K
    distances: np.ndarray  # float32, flat B*K
    # (code, message, owner node: "" unless the session lives on another node)
    error: Optional[Tuple[int, str, str]]


def _read_varint(buf: bytes, pos: int, end: int) -> Tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= end:
            raise WireError("truncated varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result & _U64_MASK, pos
        shift += 7
        if shift >= 70:
            raise WireError("varint longer than 10 bytes")


def _skip(buf: bytes, pos: int, end: int, wire_type: int) -> int:
    if wire_type == 0:
        return _read_varint(buf, pos, end)[1]
    if wire_type == 1:
        pos += 8
    elif wire_type == 2:
        n, pos = _read_varint(buf, pos, end)
        pos += n
    elif wire_type == 5:
        pos += 4
    else:  # groups (3/4) never appear in proto3 messages
        raise WireError(f"unsupported wire type {wire_type}")
    if pos > end:
        raise WireError("truncated field")
    return pos


def _concat(chunks: List[np.ndarray], empty: np.ndarray) -> np.ndarray:
    if not chunks:
        return empty
    if len(chunks) == 1:
        return chunks[0]
    return np.concatenate(chunks)


# Below this size the generated (upb, C) parser plus per-element conversion is faster
# than the fixed numpy overhead of parse_raw. With fixed64 keys the crossover measured
# between 170 and 410 bytes (one 1-D proto-action at K=10 vs K=25), down from ~3.5 KB
# when keys were varints; at B=256, K=25 parse_raw wins by ~60x.
SMALL_RESPONSE_BYTES = 256


def _schema_matches() -> bool:
    """Whether the generated NearestActionsResponse still has the field numbers and
    types parse_raw hard-codes. If the proto changes (say keys go back to varints), the
    fast path switches itself off instead of misreading bytes; update parse_raw then."""
    from google.protobuf.descriptor import FieldDescriptor as F

    expected = {
        "request_id": (1, F.TYPE_UINT64),
        "version": (2, F.TYPE_UINT64),
        "k": (3, F.TYPE_UINT32),
        "k_truncated": (4, F.TYPE_BOOL),
        "actions": (5, F.TYPE_FLOAT),
        "keys": (6, F.TYPE_FIXED64),
        "distances": (7, F.TYPE_FLOAT),
        "error": (8, F.TYPE_MESSAGE),
    }
    return _fields_match(pb.NearestActionsResponse, expected)


RAW_PATH_ENABLED = _schema_matches()


def parse_response(buf: bytes) -> RawNearest:
    """Response deserializer for the NearestActions call."""
    if len(buf) < SMALL_RESPONSE_BYTES or not RAW_PATH_ENABLED:
        return parse_generated(buf)
    return parse_raw(buf)


def parse_generated(buf: bytes) -> RawNearest:
    """Decode with the generated message class (fast for small responses)."""
    m = pb.NearestActionsResponse.FromString(buf)
    return RawNearest(
        request_id=m.request_id,
        version=m.version,
        k=m.k,
        k_truncated=m.k_truncated,
        actions=np.array(m.actions, dtype=np.float32),
        keys=np.array(m.keys, dtype=np.uint64),
        distances=np.array(m.distances, dtype=np.float32),
        error=(m.error.code, m.error.message, m.error.owner_node) if m.HasField("error") else None,
    )


def parse_raw(buf: bytes) -> RawNearest:
    """Decode straight from the wire bytes into numpy (fast for large responses)."""
    end = len(buf)
    pos = 0
    request_id = version = k = 0
    k_truncated = False
    actions: List[np.ndarray] = []
    keys: List[np.ndarray] = []
    distances: List[np.ndarray] = []
    error: Optional[Tuple[int, str, str]] = None
    while pos < end:
        tag, pos = _read_varint(buf, pos, end)
        field, wire_type = tag >> 3, tag & 7
        if wire_type == 0 and field in (1, 2, 3, 4):
            value, pos = _read_varint(buf, pos, end)
            if field == 1:
                request_id = value
            elif field == 2:
                version = value
            elif field == 3:
                k = value & 0xFFFFFFFF
            else:
                k_truncated = value != 0
        elif field in (5, 7) and wire_type == 2:
            n, pos = _read_varint(buf, pos, end)
            if pos + n > end or n % 4:
                raise WireError(f"bad packed float field {field}")
            arr = np.frombuffer(buf, dtype="<f4", count=n // 4, offset=pos).astype(np.float32)
            (actions if field == 5 else distances).append(arr)
            pos += n
        elif field in (5, 7) and wire_type == 5:
            if pos + 4 > end:
                raise WireError("truncated float")
            arr = np.frombuffer(buf, dtype="<f4", count=1, offset=pos).astype(np.float32)
            (actions if field == 5 else distances).append(arr)
            pos += 4
        elif field == 6 and wire_type == 2:
            n, pos = _read_varint(buf, pos, end)
            if pos + n > end or n % 8:
                raise WireError("bad packed keys")
            keys.append(np.frombuffer(buf, dtype="<u8", count=n // 8, offset=pos).astype(np.uint64))
            pos += n
        elif field == 6 and wire_type == 1:
            if pos + 8 > end:
                raise WireError("truncated key")
            keys.append(np.frombuffer(buf, dtype="<u8", count=1, offset=pos).astype(np.uint64))
            pos += 8
        elif field == 8 and wire_type == 2:
            n, pos = _read_varint(buf, pos, end)
            if pos + n > end:
                raise WireError("truncated error field")
            status = pb.RpcStatus()
            if error is not None:
                # A repeated singular message field merges into the earlier one.
                status.code, status.message, status.owner_node = error
            status.MergeFromString(buf[pos : pos + n])
            error = (status.code, status.message, status.owner_node)
            pos += n
        else:
            # Including keys as varints (wire type 0, what servers before fixed64 sent):
            # protobuf keeps a field of the wrong wire type as unknown, so must this.
            pos = _skip(buf, pos, end, wire_type)
    return RawNearest(
        request_id=request_id,
        version=version,
        k=k,
        k_truncated=k_truncated,
        actions=_concat(actions, _EMPTY_F32),
        keys=_concat(keys, _EMPTY_U64),
        distances=_concat(distances, _EMPTY_F32),
        error=error,
    )
