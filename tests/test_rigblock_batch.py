"""rigblock.decode_blocks (many RigBlocks at once) against decode_block one message at a time,
on messages serialized by the protobuf runtime and by encode_block, inside chunks written by
mcap's official writer and cut out by its official reader."""
from __future__ import annotations

import io

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from pipeline.formats import rigblock
from test_ingest_support import synthetic_run


def _cls(fds: bytes):
    pool = descriptor_pool.DescriptorPool()
    for fdp in descriptor_pb2.FileDescriptorSet.FromString(fds).file:
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(rigblock.SCHEMA_NAME))


def _one_by_one(data, starts, stops, numbers=rigblock.CANONICAL_NUMBERS, fds=None):
    blocks = [rigblock.decode_block(memoryview(data)[a:b], numbers, fds)
              for a, b in zip(starts, stops)]
    cols = {k: np.concatenate([b[k] for b in blocks]) for k in rigblock.FIELD_NAMES}
    return cols, np.array([b["t_ns"].size for b in blocks])


def _assert_equal(got, want):
    (g, gc), (w, wc) = got, want
    assert np.array_equal(gc, wc)
    for k in rigblock.FIELD_NAMES:
        assert g[k].dtype == w[k].dtype, k
        assert np.array_equal(g[k], w[k], equal_nan=True), k


def _payloads(cols, cuts, how):
    cls = _cls(rigblock.file_descriptor_set())
    out = []
    for i, (a, b) in enumerate(zip(cuts, cuts[1:])):
        block = {k: cols[k][a:b] for k in rigblock.FIELD_NAMES}
        if how(i) == "protobuf":
            out.append(cls(**{k: v.tolist() for k, v in block.items()}).SerializeToString())
        else:
            out.append(rigblock.encode_block(block))
    return out


def _official_chunks(data: bytes):
    """(records, starts, stops) of each chunk's rig messages: the chunks as mcap's stream
    reader gives them, each message's place found by its bytes from mcap's own reader."""
    messages = [m.data for _, _, m in make_reader(io.BytesIO(data)).iter_messages(
        topics=[rigblock.CHANNEL_TOPIC])]
    import zstandard

    out, k = [], 0
    for rec in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if not isinstance(rec, Chunk):
            continue
        records = (zstandard.ZstdDecompressor().decompress(rec.data, max_output_size=rec
                                                           .uncompressed_size)
                   if rec.compression == "zstd" else rec.data)
        starts, stops, pos = [], [], 0
        while k < len(messages) and (at := records.find(messages[k], pos)) >= 0:
            starts.append(at)
            stops.append(at + len(messages[k]))
            pos, k = stops[-1], k + 1
        if starts:
            out.append((records, np.array(starts), np.array(stops)))
    assert k == len(messages)
    return out


def _official_file(payloads, fds=None, chunk_size=30_000, other_every=0):
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                            data=fds or rigblock.file_descriptor_set())
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    note = w.register_channel(topic="/notes", message_encoding="json", schema_id=0)
    for i, p in enumerate(payloads):
        w.add_message(channel_id=cid, log_time=i, publish_time=i, data=p, sequence=i)
        if other_every and i % other_every == 0:
            w.add_message(channel_id=note, log_time=i, publish_time=i, data=b'{"i": %d}' % i)
    w.finish()
    return buf.getvalue()


@pytest.mark.parametrize("other_every", [0, 3])
def test_batched_decode_equals_per_block_decode_in_official_chunks(other_every):
    """The protobuf runtime's and encode_block's messages, equal-sized runs, a short block and
    other channels' messages between them (runs at one spacing broken)."""
    _, cols = synthetic_run(9_000, rng=np.random.default_rng(41))
    cols["x_m"][[5, 4321]] = np.nan
    cuts = list(range(0, 8_000, 250)) + [8_000, 8_463, 9_000]
    payloads = _payloads(cols, cuts, lambda i: "protobuf" if i % 4 == 1 else "ours")
    chunks = _official_chunks(_official_file(payloads, other_every=other_every))
    assert len(chunks) > 5
    n = 0
    for records, starts, stops in chunks:
        got = rigblock.decode_blocks(records, starts, stops)
        _assert_equal(got, _one_by_one(records, starts, stops))
        n += got[0]["t_ns"].size
    assert n == 9_000


def test_batched_decode_by_the_files_own_field_numbers_and_with_odd_messages():
    """A descriptor numbering the fields otherwise (the runtime's messages follow it), a
    message of the same length with two fields swapped, a multi-byte valve varint, an empty
    block: all as decode_block gives them, in their places."""
    numbers = {name: number for number, name, _, _ in rigblock.FIELDS}
    numbers.update(x_m=3, p_a_pa=2, valve=12)
    fdp = descriptor_pb2.FileDescriptorProto(name="other/rig.proto", package="aircap",
                                             syntax="proto3")
    msg = fdp.message_type.add(name="RigBlock")
    for _, name, _, ftype in rigblock.FIELDS:
        msg.field.add(name=name, number=numbers[name], type=ftype,
                      label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED)
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    cls, by_number = _cls(fds), rigblock.field_numbers(fds)
    _, cols = synthetic_run(3_000, rng=np.random.default_rng(42))
    cols["valve"] = cols["valve"].astype(np.int64)
    cols["valve"][2_150] = 300
    payloads = []
    for a in range(0, 3_000, 100):
        block = {k: cols[k][a:a + 100] for k in rigblock.FIELD_NAMES}
        payloads.append(cls(**{k: v.tolist() for k, v in block.items()}).SerializeToString())
    swapped = bytearray(payloads[7])  # fields p_a_pa (number 2) and x_m (3) in file order
    first = 1 + 2 + 800             # t_ns: tag, two length bytes, 800 bytes
    a, b = swapped[first:first + 803], swapped[first + 803:first + 1606]
    swapped[first:first + 1606] = b + a
    payloads[7] = bytes(swapped)
    payloads.insert(12, b"")
    data = b"".join(b"\x00" * 31 + p for p in payloads)  # as in a chunk: record headers between
    stops = np.cumsum([31 + len(p) for p in payloads])
    starts = stops - [len(p) for p in payloads]
    got = rigblock.decode_blocks(data, starts, stops, by_number, fds)
    _assert_equal(got, _one_by_one(data, starts, stops, by_number, fds))
    assert got[0]["valve"].dtype == np.int64 and got[0]["t_ns"].size == 3_000
    assert np.array_equal(got[0]["x_m"], cols["x_m"])


def test_a_bad_message_in_a_batch_is_named_by_its_index():
    _, cols = synthetic_run(500, rng=np.random.default_rng(43))
    payloads = _payloads(cols, list(range(0, 501, 100)), lambda i: "ours")
    bad = bytearray(payloads[3])
    bad[-2:] = b"\x81\x01"  # the last two valve bytes become one varint: 99 values
    payloads[3] = bytes(bad)
    data = b"".join(payloads)
    stops = np.cumsum([len(p) for p in payloads])
    with pytest.raises(rigblock.BlockDecodeError, match="differ in length") as exc:
        rigblock.decode_blocks(data, stops - [len(p) for p in payloads], stops)
    assert exc.value.index == 3
