"""The `aircap.RigBlock` protobuf message of the MCAP block layout (docs: rig-log-format.md).

The schema is built in code (no protoc step) and serialized as a FileDescriptorSet for the MCAP
schema record. Encoding is done directly on the packed fixed-width fields, which is exact and
about two orders of magnitude faster than filling a protobuf message sample by sample; the test
suite checks that the protobuf library decodes it to the same values.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from google.protobuf import descriptor_pb2

SCHEMA_NAME = "aircap.RigBlock"
CHANNEL_TOPIC = "/rig/block"

# (field number, name, numpy dtype written, protobuf type)
FIELDS = (
    (1, "t_ns", "<i8", descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64),
    (2, "x_m", "<f8", descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE),
    (3, "p_a_pa", "<f8", descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE),
    (4, "p_b_pa", "<f8", descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE),
    (5, "p_r_pa", "<f8", descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE),
    (6, "p_s_pa", "<f8", descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE),
    (7, "valve", "varint", descriptor_pb2.FieldDescriptorProto.TYPE_INT32),
)
FIELD_NAMES = tuple(f[1] for f in FIELDS)


def file_descriptor_set() -> bytes:
    """Serialized FileDescriptorSet holding aircap.RigBlock (proto3, packed repeated fields)."""
    fdp = descriptor_pb2.FileDescriptorProto(name="aircap/rig_block.proto", package="aircap",
                                             syntax="proto3")
    msg = fdp.message_type.add(name="RigBlock")
    for number, name, _, ftype in FIELDS:
        msg.field.add(name=name, number=number, type=ftype,
                      label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED)
    return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def encode_block(columns: dict[str, np.ndarray]) -> bytes:
    """Serialize one RigBlock from equal-length 1-D arrays keyed by FIELD_NAMES.

    `t_ns` must be int64 ns since the epoch; `valve` must hold only 0 and 1 (one varint byte
    each). Raises ValueError on unequal lengths or other valve values.
    """
    n = len(columns["t_ns"])
    parts = []
    for number, name, dtype, _ in FIELDS:
        arr = np.asarray(columns[name])
        if arr.shape != (n,):
            raise ValueError(f"RigBlock field {name} has shape {arr.shape}; expected ({n},)")
        if n == 0:
            continue
        if dtype == "varint":
            if not np.isin(arr, (0, 1)).all():
                raise ValueError("RigBlock field valve holds values other than 0 and 1")
            payload = arr.astype(np.uint8).tobytes()
        else:
            payload = arr.astype(dtype, copy=False).tobytes()
        parts.append(_varint((number << 3) | 2) + _varint(len(payload)) + payload)
    return b"".join(parts)


# --------------------------------------------------------------------------- decoding

_T = descriptor_pb2.FieldDescriptorProto
# Types a file's descriptor may give each field and still be read exactly: t_ns as any 8-byte
# integer, the signals as double, valve as a plain (not zigzag) varint.
_ACCEPTED_TYPES = {"t_ns": (_T.TYPE_SFIXED64, _T.TYPE_FIXED64),
                   "valve": (_T.TYPE_INT32, _T.TYPE_INT64, _T.TYPE_UINT32, _T.TYPE_UINT64)}
_WIDTH_DTYPES = {name: np.dtype(dt) for _, name, dt, _ in FIELDS if dt != "varint"}


def field_numbers(descriptor_set: bytes) -> dict[int, str]:
    """{field number: name in FIELD_NAMES} as a file's own FileDescriptorSet numbers the fields
    of aircap.RigBlock, so that files numbering them otherwise are read by their descriptor.

    Raises ValueError naming the mismatch: not a FileDescriptorSet, no aircap.RigBlock in it,
    a field missing, not repeated, or of a type that is not read exactly (a float signal).
    """
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(descriptor_set))
    except Exception as exc:  # protobuf's DecodeError has no stable import path
        raise ValueError(f"schema data is not a protobuf FileDescriptorSet ({exc})") from None
    found = [m for f in fds.file for m in f.message_type
             if (f"{f.package}.{m.name}" if f.package else m.name) == SCHEMA_NAME]
    if not found:
        raise ValueError(f"schema's FileDescriptorSet has no message {SCHEMA_NAME}")
    by_name = {f.name: f for f in found[0].field}
    out = {}
    for _, name, _, _ in FIELDS:
        f = by_name.get(name)
        if f is None:
            raise ValueError(f"schema {SCHEMA_NAME} has no field {name}")
        accepted = _ACCEPTED_TYPES.get(name, (_T.TYPE_DOUBLE,))
        if f.type not in accepted or f.label != _T.LABEL_REPEATED:
            raise ValueError(f"schema {SCHEMA_NAME} field {name} (number {f.number}) is "
                             f"{_T.Label.Name(f.label)} {_T.Type.Name(f.type)}; expected "
                             f"repeated {' or '.join(_T.Type.Name(t) for t in accepted)}")
        out[f.number] = name
    return out


CANONICAL_NUMBERS = {number: name for number, name, _, _ in FIELDS}


def _read_varint(buf, pos: int, end: int) -> tuple[int, int]:
    result = shift = 0
    while pos < end and shift < 70:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
    raise ValueError("a varint runs past the message end or over 10 bytes")


def _packed_varints(payload: memoryview) -> np.ndarray:
    arr = np.frombuffer(payload, dtype=np.uint8)
    if arr.size == 0 or arr.max() < 0x80:
        return arr  # one-byte varints: the bytes are the values
    values, pos, end = [], 0, len(payload)
    while pos < end:
        v, pos = _read_varint(payload, pos, end)
        values.append(v - (1 << 64) if v >= 1 << 63 else v)
    return np.asarray(values, dtype=np.int64)


def decode_block(data, numbers: dict[int, str] = CANONICAL_NUMBERS,
                 descriptor_set: bytes | None = None) -> dict[str, np.ndarray]:
    """Decode one serialized aircap.RigBlock into arrays keyed by FIELD_NAMES.

    `numbers` maps field numbers to names (field_numbers of the file's schema). Packed fields,
    what the format prescribes, are taken as arrays viewing `data` (no per-sample work; valve
    uint8 when every value is a one-byte varint, else int64). Unpacked encodings (legal
    protobuf) go through the protobuf library with `descriptor_set`. Raises ValueError if the
    message does not parse or its fields differ in length.
    """
    view = memoryview(data)
    end, pos = len(view), 0
    parts: dict[str, list] = {}
    try:
        while pos < end:
            tag = view[pos]  # one-byte tags (fields 1..15) without a call
            tag, pos = (tag, pos + 1) if tag < 0x80 else _read_varint(view, pos, end)
            number, wire = tag >> 3, tag & 7
            name = numbers.get(number)
            if wire == 2:
                n, pos = _read_varint(view, pos, end)
                if pos + n > end:
                    raise ValueError(f"field {number} runs past the message end")
                payload, pos = view[pos:pos + n], pos + n
                if name == "valve":
                    parts.setdefault(name, []).append(_packed_varints(payload))
                elif name is not None:
                    if n % 8:
                        raise ValueError(f"field {name} has {n} bytes, not a multiple of 8")
                    parts.setdefault(name, []).append(np.frombuffer(payload, _WIDTH_DTYPES[name]))
            elif name is not None:  # an unpacked repeated field
                return _decode_with_protobuf(bytes(view), descriptor_set or file_descriptor_set())
            elif wire == 0:
                _, pos = _read_varint(view, pos, end)
            elif wire in (1, 5):
                pos += 8 if wire == 1 else 4
            else:
                raise ValueError(f"wire type {wire} of field {number}")
        if pos != end:
            raise ValueError("message ends inside a field")
    except ValueError as exc:
        raise ValueError(f"RigBlock does not parse: {exc}") from None
    out = {}
    for name in FIELD_NAMES:
        got = parts.get(name, [])
        out[name] = (got[0] if len(got) == 1 else np.concatenate(got) if got else
                     np.empty(0, np.uint8 if name == "valve" else _WIDTH_DTYPES[name]))
    _check_lengths(out)
    return out


def _decode_with_protobuf(data: bytes, descriptor_set: bytes) -> dict[str, np.ndarray]:
    try:
        msg = _message_class(descriptor_set).FromString(data)
    except Exception as exc:  # protobuf's DecodeError has no stable import path
        raise ValueError(f"RigBlock does not parse: {exc}") from None
    out = {name: np.asarray(getattr(msg, name), dtype=np.int64 if dtype in ("<i8", "varint")
                            else np.float64) for _, name, dtype, _ in FIELDS}
    _check_lengths(out)
    return out


@functools.lru_cache(maxsize=8)
def _message_class(descriptor_set: bytes):
    from google.protobuf import descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fdp in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file:
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(SCHEMA_NAME))


def _check_lengths(out: dict[str, np.ndarray]) -> None:
    n = out["t_ns"].size
    bad = [f"{k}={v.size}" for k, v in out.items() if v.size != n]
    if bad:
        raise ValueError(f"RigBlock fields differ in length: t_ns={n}, {', '.join(bad)}")


# --------------------------------------------------------------------------- many blocks at once

class BlockDecodeError(ValueError):
    """A message of a batch (decode_blocks) does not decode; `index` is its place in the batch."""

    def __init__(self, index: int, problem: str):
        super().__init__(problem)
        self.index = index


@dataclass(frozen=True)
class _Packed:
    """Where the fields lie in a message of the plain packed form (every field of FIELD_NAMES
    once, length-delimited, `n` values each, valve one byte a value, no other field); messages
    of the same length whose bytes outside the payloads (tags and lengths) are the same parse
    the same way."""

    length: int
    n: int
    dtype: np.dtype            # a structured view of one message: a field an (n,) sub-array
    valve_at: int
    head_at: np.ndarray        # offsets of the bytes outside the payloads
    head: np.ndarray           # their values


def _packed(msg: memoryview, numbers: dict[int, str]) -> _Packed | None:
    """The plain packed layout of `msg`, or None if it is written otherwise."""
    end, pos, found = len(msg), 0, {}
    try:
        while pos < end:
            tag, pos = _read_varint(msg, pos, end)
            name = numbers.get(tag >> 3)
            if tag & 7 != 2 or name is None or name in found:
                return None
            size, pos = _read_varint(msg, pos, end)
            if pos + size > end:
                return None
            found[name], pos = (pos, size), pos + size
    except ValueError:
        return None
    if len(found) != len(FIELD_NAMES):
        return None
    n = found["valve"][1]
    if n == 0 or any(found[k][1] != 8 * n for k in _WIDTH_DTYPES):
        return None
    inside = np.zeros(end, bool)
    for at, size in found.values():
        inside[at:at + size] = True
    head_at = np.flatnonzero(~inside)
    names = list(_WIDTH_DTYPES)
    dtype = np.dtype({"names": names, "formats": [(_WIDTH_DTYPES[k], (n,)) for k in names],
                      "offsets": [found[k][0] for k in names], "itemsize": end})
    return _Packed(end, n, dtype, found["valve"][0], head_at,
                   np.frombuffer(msg, np.uint8)[head_at])


def decode_blocks(data, starts, stops, numbers: dict[int, str] = CANONICAL_NUMBERS,
                  descriptor_set: bytes | None = None, into=None
                  ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Decode the RigBlocks data[starts[i]:stops[i]] (e.g. one chunk's messages) into columns
    keyed by FIELD_NAMES, the blocks one after the other; also each block's sample count.
    `into(n, wide)`, if given, returns the columns to fill (n rows each; valve int64 if `wide`,
    else uint8 or int64), e.g. views of a reader's output: no copy of the batch in between.
    `wide`: a value of valve does not fit uint8.

    The same values as concatenating decode_block of each message (valve uint8 unless a value
    does not fit a byte, then int64). Messages laid out like the first one in the plain
    packed form (what encode_block and the rig write) are copied per run of equally spaced
    messages through one structured view, with no per-message Python work; any other message
    goes through decode_block. Raises BlockDecodeError (its `index` in the batch) where a
    message does not decode.
    """
    starts = np.asarray(starts, np.int64)
    stops = np.asarray(stops, np.int64)
    m = starts.size
    view, raw = memoryview(data), np.frombuffer(data, np.uint8)
    lay = _packed(view[starts[0]:stops[0]], numbers) if m else None
    fast = np.zeros(m, bool)
    valves = None
    if lay is not None:
        cand = np.flatnonzero(stops - starts == lay.length)
        heads = raw[starts[cand, None] + lay.head_at]
        valves = raw[starts[cand, None] + (lay.valve_at + np.arange(lay.n))]
        good = (heads == lay.head).all(axis=1) & (valves < 0x80).all(axis=1)
        fast[cand[good]] = True
        valves = valves[good]
    blocks = {}
    for i in np.flatnonzero(~fast).tolist():
        try:
            blocks[i] = decode_block(view[starts[i]:stops[i]], numbers, descriptor_set)
        except ValueError as exc:
            raise BlockDecodeError(i, str(exc)) from None
    counts = np.full(m, lay.n if lay is not None else 0, np.int64)
    for i, b in blocks.items():
        counts[i] = b["t_ns"].size
    first = np.cumsum(counts) - counts
    wide = any(v.dtype != np.uint8 and v.size and (v.min() < 0 or v.max() > 255)
               for v in (b["valve"] for b in blocks.values()))
    total = int(counts.sum())
    out = into(total, wide) if into is not None else {
        name: np.empty(total, _WIDTH_DTYPES.get(name, np.int64 if wide else np.uint8))
        for name in FIELD_NAMES}
    for i, b in blocks.items():
        for name in FIELD_NAMES:
            out[name][first[i]:first[i] + counts[i]] = b[name]
    if valves is not None and valves.size:
        rows = first[fast]
        out["valve"][(rows[:, None] + np.arange(lay.n)).ravel()] = valves.ravel()
        _copy_runs(out, data, np.flatnonzero(fast), starts, first, lay)
    return out, counts


def _copy_runs(out: dict[str, np.ndarray], data, fast: np.ndarray, starts: np.ndarray,
               first: np.ndarray, lay: _Packed) -> None:
    """The width fields of the fast messages, one structured view per run of messages that
    follow each other at one spacing."""
    k, total = 0, fast.size
    while k < total:
        j = k + 1
        step = int(starts[fast[j]] - starts[fast[k]]) if j < total and fast[j] == fast[k] + 1 \
            else lay.length
        while (j < total and fast[j] == fast[j - 1] + 1
               and starts[fast[j]] - starts[fast[j - 1]] == step):
            j += 1
        count = j - k
        msgs = np.ndarray((count,), lay.dtype, buffer=data, offset=int(starts[fast[k]]),
                          strides=(step,))
        row = int(first[fast[k]])
        for name in _WIDTH_DTYPES:
            out[name][row:row + count * lay.n].reshape(count, lay.n)[:] = msgs[name]
        k = j
