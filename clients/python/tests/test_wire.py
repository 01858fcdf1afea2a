"""The hand-rolled NearestActions codec (adaspace._wire) against the generated protobuf
classes: byte-identical requests, and responses decoded identically in every encoding
protobuf allows (packed, unpacked, split chunks, unknown fields)."""

from __future__ import annotations

import numpy as np
import pytest
from google.protobuf.message import DecodeError

from adaspace import _wire
from adaspace._proto import action_space_pb2 as pb

SID = "1b4e28ba-2fa1-41d2-883f-0016d3cca427"


def varint(v):
    return _wire.encode_varint(v)


@pytest.mark.parametrize("seed", range(30))
def test_request_bytes_equal_protobuf(seed):
    rng = np.random.default_rng(seed)
    b, n = int(rng.integers(0, 5)), int(rng.integers(1, 4))
    x = rng.normal(size=(b, n)).astype(np.float32)
    k = [0, 1, 25, 300, 2**32 - 1][int(rng.integers(0, 5))]
    record = bool(rng.integers(0, 2))
    rid = [0, 1, 127, 128, 2**40, 2**64 - 1][int(rng.integers(0, 6))]
    ours = _wire.serialize_request(_wire.NearestRequest(_wire.NearestRequest.session_field_for(SID), x, k, record, rid))
    theirs = pb.NearestActionsRequest(
        session_id=SID, proto_actions=x.ravel().tolist(), k=k, record=record, request_id=rid
    ).SerializeToString()
    assert ours == theirs
    back = pb.NearestActionsRequest.FromString(ours)
    np.testing.assert_array_equal(np.array(back.proto_actions, dtype=np.float32), x.ravel())


def random_response(rng):
    b, kk, n = int(rng.integers(0, 4)), int(rng.integers(0, 30)), int(rng.integers(1, 4))
    keys = rng.integers(0, 2**63, size=b * kk, dtype=np.uint64)
    keys[: min(3, keys.size)] = [2**64 - 1, 0, 127][: min(3, keys.size)]
    return pb.NearestActionsResponse(
        request_id=int(rng.integers(0, 2**62)),
        version=int(rng.integers(0, 1000)),
        k=kk,
        k_truncated=bool(rng.integers(0, 2)),
        actions=rng.normal(size=b * kk * n).astype(np.float32).tolist(),
        keys=keys.tolist(),
        distances=rng.uniform(size=b * kk).astype(np.float32).tolist(),
    )


PARSERS = [_wire.parse_raw, _wire.parse_generated, _wire.parse_response]


def check_same(raw, msg):
    assert raw.request_id == msg.request_id and raw.version == msg.version
    assert raw.k == msg.k and raw.k_truncated == msg.k_truncated
    assert raw.actions.dtype == np.float32 and raw.keys.dtype == np.uint64 and raw.distances.dtype == np.float32
    np.testing.assert_array_equal(raw.actions, np.array(msg.actions, dtype=np.float32))
    np.testing.assert_array_equal(raw.keys, np.array(msg.keys, dtype=np.uint64))
    np.testing.assert_array_equal(raw.distances, np.array(msg.distances, dtype=np.float32))
    if msg.HasField("error"):
        assert raw.error == (msg.error.code, msg.error.message, msg.error.owner_node)
    else:
        assert raw.error is None


@pytest.mark.parametrize("seed", range(50))
def test_packed_responses_decode_like_protobuf(seed):
    msg = random_response(np.random.default_rng(seed))
    for parse in PARSERS:
        raw = parse(msg.SerializeToString())
        check_same(raw, msg)
        assert raw.actions.flags.writeable and raw.keys.flags.writeable


def unpacked(msg):
    """The same message with repeated fields unpacked, split, and interleaved with
    unknown fields: all legal encodings protobuf parsers must accept."""
    out = bytearray()
    out += b"\x08" + varint(msg.request_id)
    out += b"\xa0\x06" + varint(7)  # unknown field 100, varint
    out += b"\xaa\x06" + varint(3) + b"abc"  # unknown field 101, bytes
    out += b"\x10" + varint(999)  # version, overwritten below: last one wins
    out += b"\x10" + varint(msg.version)
    out += b"\x18" + varint(msg.k) + b"\x20" + varint(int(msg.k_truncated))
    acts = np.array(msg.actions, dtype="<f4")
    half = acts.size // 2
    packed = acts[:half].tobytes()
    out += b"\x2a" + varint(len(packed)) + packed
    for a in acts[half:]:
        out += b"\x2d" + a.tobytes()
    keys = np.array(msg.keys, dtype="<u8")
    for key in keys[: keys.size // 2]:
        out += b"\x31" + key.tobytes()
    rest = keys[keys.size // 2 :].tobytes()
    out += b"\x32" + varint(len(rest)) + rest
    out += b"\x39" + b"\x00" * 8  # unknown fixed64
    for d in np.array(msg.distances, dtype="<f4"):
        out += b"\x3d" + d.tobytes()
    return bytes(out)


@pytest.mark.parametrize("seed", range(30))
def test_unpacked_and_split_encodings(seed):
    msg = random_response(np.random.default_rng(100 + seed))
    data = unpacked(msg)
    parsed = pb.NearestActionsResponse.FromString(data)  # the encoding is legal...
    parsed.DiscardUnknownFields()
    assert parsed == msg  # ...and means the same message
    for parse in PARSERS:
        check_same(parse(data), msg)


def test_varint_keys_are_unknown_fields_as_in_protobuf():
    # What a server from before fixed64 sends: protobuf keeps a wrong-wire-type field as
    # unknown, so both parsers must return no keys (the client then reports the
    # mismatch) rather than the fast path decoding what the generated one drops.
    old = b"\x08\x05\x18\x02" + b"".join(b"\x30" + varint(v) for v in [(3 << 58) | 5, 2**64 - 1])
    assert len(pb.NearestActionsResponse.FromString(old).keys) == 0
    for parse in PARSERS:
        raw = parse(old)
        assert raw.request_id == 5 and raw.k == 2 and raw.keys.size == 0


def test_error_response():
    msg = pb.NearestActionsResponse(request_id=9, error=pb.RpcStatus(code=3, message="k must be >= 1"))
    moved = pb.NearestActionsResponse(request_id=2, error=pb.RpcStatus(code=9, message="elsewhere", owner_node="eu-3"))
    empty_error = pb.NearestActionsResponse(request_id=1, error=pb.RpcStatus())
    for parse in PARSERS:
        raw = parse(msg.SerializeToString())
        assert raw.error == (3, "k must be >= 1", "") and raw.request_id == 9 and raw.keys.size == 0
        assert parse(empty_error.SerializeToString()).error == (0, "", "")
        assert parse(moved.SerializeToString()).error == (9, "elsewhere", "eu-3")


@pytest.mark.parametrize(
    "data",
    [
        b"\x08",
        b"\x2a\x05\x00\x00",
        b"\x32\x02\x80",
        b"\x32\x04" + b"\x00" * 4,  # packed fixed64 not a multiple of 8 bytes
        b"\x31" + b"\x00" * 7,  # truncated fixed64
        b"\x0b",
        b"\x08" + b"\xff" * 11,
    ],
)
def test_malformed_bytes_raise(data):
    with pytest.raises(DecodeError):  # the generated parser agrees they are malformed
        pb.NearestActionsResponse.FromString(data)
    with pytest.raises(_wire.WireError):
        _wire.parse_raw(data)


def test_large_responses_take_the_raw_path(monkeypatch):
    rng = np.random.default_rng(7)
    msg = random_response(rng)
    while msg.ByteSize() < _wire.SMALL_RESPONSE_BYTES:
        msg.actions.extend(rng.normal(size=500).astype(np.float32).tolist())
        msg.keys.extend(rng.integers(0, 2**64 - 1, size=500, dtype=np.uint64).tolist())

    def generated(buf):
        raise AssertionError("a large response went to the generated parser")

    monkeypatch.setattr(_wire, "parse_generated", generated)
    check_same(_wire.parse_response(msg.SerializeToString()), msg)


def test_fast_path_matches_the_generated_schema():
    # If this fails, the proto changed under parse_raw: parse_response has fallen back
    # to the generated parser; update parse_raw (and this test) to the new schema.
    assert _wire.RAW_PATH_ENABLED and _wire.REQUEST_PATH_ENABLED


def test_request_fallback_encodes_the_same(monkeypatch):
    x = np.array([[0.25, -1.5]], dtype=np.float32)
    req = _wire.NearestRequest(_wire.NearestRequest.session_field_for(SID), x, 3, False, 42)
    fast = _wire.serialize_request(req)
    monkeypatch.setattr(_wire, "REQUEST_PATH_ENABLED", False)
    assert _wire.serialize_request(req) == fast
