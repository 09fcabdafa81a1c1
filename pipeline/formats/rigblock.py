"""The `aircap.RigBlock` protobuf message of the MCAP block layout (docs: rig-log-format.md).

The schema is built in code (no protoc step) and serialized as a FileDescriptorSet for the MCAP
schema record. Encoding is done directly on the packed fixed-width fields, which is exact and
about two orders of magnitude faster than filling a protobuf message sample by sample; the test
suite checks that the protobuf library decodes it to the same values.
"""
from __future__ import annotations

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
