"""MCAP block and sample layouts: exact round trips, salvage of truncated and corrupted files."""
from __future__ import annotations

import io
import json
import struct

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from pipeline.errors import InputFileError
from pipeline.formats import rigblock
from pipeline.formats.mcap_read import MAGIC, decode_block, read_mcap
from pipeline.formats.mcap_sample import write_sample_mcap
from test_ingest_support import P_ATM, block_bytes, synthetic_run

SIGNALS = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")


def _assert_same(run, cols, n=None, start=0):
    n = cols["t_ns"].size if n is None else n
    sl = slice(start, start + n)
    assert np.array_equal(run.t_ns, cols["t_ns"][sl])
    for name in SIGNALS:
        assert np.array_equal(run.signals[name], cols[name][sl], equal_nan=True), name
    assert np.array_equal(run.valve, cols["valve"][sl])


def _chunk_offsets(data: bytes) -> list[tuple[int, int]]:
    """(start, end) byte offsets of every Chunk record, found by walking the records."""
    pos, out = len(MAGIC), []
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            out.append((pos, pos + 9 + length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("per_block", [1, 7, 1000])
def test_block_layout_round_trip_is_exact(compression, per_block):
    meta, cols = synthetic_run(1500, rng=np.random.default_rng(per_block))
    cols["x_m"][10] = np.nan  # a dropout survives as NaN
    data = block_bytes(meta, cols, samples_per_block=per_block, chunk_size=20_000,
                       compression=compression)
    run = read_mcap(io.BytesIO(data), threads=2)
    assert run.format == "mcap-block" and run.t_absolute
    assert run.meta == meta and run.damage == [] and run.recovered_fraction == 1.0
    _assert_same(run, cols)


def test_block_layout_reads_a_real_file_through_mmap(tmp_path):
    meta, cols = synthetic_run(3000, reservoir=False)
    path = tmp_path / "run.mcap"
    path.write_bytes(block_bytes(meta, cols, chunk_size=10_000))
    with open(path, "rb") as fh:
        run = read_mcap(fh, str(path), threads=1)
    _assert_same(run, cols)
    assert np.isnan(run.signals["p_r_pa"]).all()


def _rigblock_class():
    pool = descriptor_pool.DescriptorPool()
    for fdp in descriptor_pb2.FileDescriptorSet.FromString(rigblock.file_descriptor_set()).file:
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(rigblock.SCHEMA_NAME))


def test_decode_block_agrees_with_the_protobuf_library():
    _, cols = synthetic_run(257, rng=np.random.default_rng(3))
    block = {name: cols[name] for name in rigblock.FIELD_NAMES}
    fast = decode_block(rigblock.encode_block(block))
    msg = _rigblock_class().FromString(rigblock.encode_block(block))
    for name in rigblock.FIELD_NAMES:
        assert np.array_equal(fast[name], np.asarray(getattr(msg, name)), equal_nan=True)
    # A message serialized by the protobuf library itself (with a multi-byte valve varint and
    # an unknown field appended) decodes to the same values through the general path.
    cls = _rigblock_class()
    m = cls(t_ns=[1, 2, 3], x_m=[0.1, 0.2, 0.3], p_a_pa=[1e5] * 3, p_b_pa=[2e5] * 3,
            p_r_pa=[float("nan")] * 3, p_s_pa=[6e5] * 3, valve=[0, 1, 300])
    out = decode_block(m.SerializeToString() + b"\x48\x05")  # field 9, varint 5
    assert out["t_ns"].tolist() == [1, 2, 3] and out["valve"].tolist() == [0, 1, 300]
    with pytest.raises(ValueError, match="differ in length"):
        decode_block(cls(t_ns=[1, 2], x_m=[0.1]).SerializeToString())


def test_sample_layout_round_trip_absolute_is_exact_and_dropouts_are_nan():
    meta, cols = synthetic_run(1200, rng=np.random.default_rng(5))
    cols["p_b_pa"][[3, 500]] = np.nan
    buf = io.BytesIO()
    assert write_sample_mcap(buf, meta, cols, chunk_size=8_000) == 1200
    run = read_mcap(io.BytesIO(buf.getvalue()))
    assert run.format == "mcap-sample" and run.meta == meta
    _assert_same(run, cols)


def test_sample_layout_gauge_pressures_come_back_absolute():
    meta, cols = synthetic_run(600, reservoir=False)
    meta["p_atm_pa"] = "98000"
    buf = io.BytesIO()
    write_sample_mcap(buf, meta, cols, pressure_reference="gauge", compression="none")
    raw = buf.getvalue()
    _, channel, message = next(make_reader(io.BytesIO(raw)).iter_messages())
    assert channel.metadata == {"pressure_reference": "gauge"}
    first = json.loads(message.data)
    assert first["p_s_pa"] == pytest.approx(cols["p_s_pa"][0] - 98000.0, abs=1e-9)
    run = read_mcap(io.BytesIO(raw))
    for name in ("p_a_pa", "p_b_pa", "p_s_pa"):
        np.testing.assert_allclose(run.signals[name], cols[name], rtol=0, atol=1e-9)
    assert np.isnan(run.signals["p_r_pa"]).all()
    assert any("gauge pressures converted with p_atm_pa=98000" in n for n in run.notes)


def test_truncation_at_many_offsets_recovers_a_prefix_never_more():
    meta, cols = synthetic_run(6000, rng=np.random.default_rng(7))
    data = block_bytes(meta, cols, samples_per_block=250, chunk_size=30_000)
    chunks = _chunk_offsets(data)
    assert len(chunks) >= 5
    first_chunk_end = chunks[0][1]
    offsets = sorted(set(list(range(0, len(data), max(1, len(data) // 151)))
                         + [s for s, _ in chunks] + [e for _, e in chunks]
                         + [e - 1 for _, e in chunks] + [len(data) - 1]))
    for cut in offsets:
        try:
            run = read_mcap(io.BytesIO(data[:cut]))
        except InputFileError as exc:
            assert cut < first_chunk_end, f"cut at {cut}: {exc}"
            continue
        n = run.n_samples
        assert n <= 6000
        _assert_same(run, cols, n)  # what is recovered is exactly the written prefix
        if cut >= first_chunk_end:
            assert n > 0, cut
        assert run.damage, f"cut at {cut} of {len(data)} not reported"
        assert 0.0 <= run.recovered_fraction <= 1.0


def test_a_flipped_bit_in_any_chunk_loses_that_chunk_only():
    meta, cols = synthetic_run(4000, rng=np.random.default_rng(8))
    data = block_bytes(meta, cols, samples_per_block=500, chunk_size=20_000)
    chunks = _chunk_offsets(data)
    per_chunk = []
    for start, end in chunks:
        bad = bytearray(data)
        bad[(start + end) // 2] ^= 0x20
        run = read_mcap(io.BytesIO(bytes(bad)))
        assert len(run.damage) == 1 and f"chunk at byte {start}" in run.damage[0]
        assert "CRC" in run.damage[0] or "decompress" in run.damage[0]
        kept = set(run.t_ns.tolist())
        assert kept < set(cols["t_ns"].tolist())
        per_chunk.append(4000 - run.n_samples)
        # the samples kept are exactly the written ones
        idx = np.searchsorted(cols["t_ns"], run.t_ns)
        assert np.array_equal(run.signals["p_a_pa"], cols["p_a_pa"][idx])
        assert 0.0 < run.recovered_fraction < 1.0
        assert abs(run.recovered_fraction - run.n_samples / 4000) < 0.02
    assert sum(per_chunk) == 4000  # every sample belongs to exactly one chunk


def _uncompressed_block_file_without_crc(meta, cols) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=10_000, compression=CompressionType.NONE, enable_crcs=False)
    w.start(profile="", library="test")
    w.add_metadata("run", meta)
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                            data=rigblock.file_descriptor_set())
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    for s in range(0, cols["t_ns"].size, 100):
        block = {k: cols[k][s:s + 100] for k in rigblock.FIELD_NAMES}
        w.add_message(channel_id=cid, log_time=int(block["t_ns"][0]),
                      publish_time=int(block["t_ns"][0]), data=rigblock.encode_block(block))
    w.finish()
    return buf.getvalue()


def test_without_chunk_crcs_a_flipped_bit_passes_and_the_reader_says_so():
    meta, cols = synthetic_run(1000)
    data = bytearray(_uncompressed_block_file_without_crc(meta, cols))
    target = data.index(np.float64(cols["p_a_pa"][500]).tobytes())
    data[target + 7] ^= 0x01
    run = read_mcap(io.BytesIO(bytes(data)))
    assert run.damage == [] and run.n_samples == 1000
    assert run.signals["p_a_pa"][500] != cols["p_a_pa"][500]
    assert any("without CRC" in n for n in run.notes)


def test_garbage_and_foreign_files_raise_input_file_error_only():
    rng = np.random.default_rng(11)
    for i in range(60):
        blob = MAGIC + rng.integers(0, 256, int(rng.integers(0, 3000)), dtype=np.uint8).tobytes()
        try:
            run = read_mcap(io.BytesIO(blob), f"junk{i}.mcap")
        except InputFileError as exc:
            assert f"junk{i}.mcap" in str(exc)
        else:  # pragma: no cover - random data that happens to be a rig log
            assert run.n_samples >= 0
    with pytest.raises(InputFileError, match="not an MCAP file"):
        read_mcap(io.BytesIO(b"PK\x03\x04 zip"), "a.mcap")
    with pytest.raises(InputFileError, match="not an MCAP file"):
        read_mcap(io.BytesIO(b""), "empty.mcap")


def test_a_file_without_a_rig_channel_is_named_as_such():
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/camera", message_encoding="json", schema_id=sid)
    w.add_message(channel_id=cid, log_time=1, publish_time=1, data=b"{}")
    w.finish()
    with pytest.raises(InputFileError, match=r"no /rig/block or /rig/sample channel.*/camera"):
        read_mcap(io.BytesIO(buf.getvalue()), "cam.mcap")


def test_block_channel_with_a_foreign_schema_is_rejected():
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(name="other.Msg", encoding="protobuf", data=b"")
    cid = w.register_channel(topic="/rig/block", message_encoding="protobuf", schema_id=sid)
    w.add_message(channel_id=cid, log_time=1, publish_time=1, data=b"")
    w.finish()
    with pytest.raises(InputFileError, match="expected protobuf aircap.RigBlock"):
        read_mcap(io.BytesIO(buf.getvalue()), "f.mcap")


def test_sample_message_that_is_not_json_is_named():
    meta, cols = synthetic_run(100)
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start()
    w.add_metadata("run", meta)
    sid = w.register_schema(name="aircap.RigSample", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/rig/sample", message_encoding="json", schema_id=sid,
                             metadata={"pressure_reference": "absolute"})
    for i in range(5):
        w.add_message(channel_id=cid, log_time=i, publish_time=i,
                      data=b'{"x_m": 0.1, "valve": 1}' if i != 3 else b'{"x_m": oops}')
    w.finish()
    with pytest.raises(InputFileError, match=r"sample message 3 .*not a valid RigSample"):
        read_mcap(io.BytesIO(buf.getvalue()), "s.mcap")


def test_sample_layout_needs_a_pressure_reference():
    meta, cols = synthetic_run(100)
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    w.add_metadata("run", meta)
    sid = w.register_schema(name="aircap.RigSample", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/rig/sample", message_encoding="json", schema_id=sid)
    w.add_message(channel_id=cid, log_time=1, publish_time=1, data=b'{"valve": 1}')
    w.finish()
    with pytest.raises(InputFileError, match="pressure_reference=''"):
        read_mcap(io.BytesIO(buf.getvalue()), "s.mcap")


def test_writers_refuse_bad_inputs():
    meta, cols = synthetic_run(10)
    with pytest.raises(ValueError, match="pressure_reference"):
        write_sample_mcap(io.BytesIO(), meta, cols, pressure_reference="relative")
    bad = dict(cols, t_ns=cols["t_ns"][::-1].copy())
    with pytest.raises(ValueError, match="strictly increasing"):
        write_sample_mcap(io.BytesIO(), meta, bad)
    assert P_ATM == 101325.0


def test_valve_values_that_do_not_fit_a_byte_come_through_as_found():
    cls = _rigblock_class()
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    meta, _ = synthetic_run(10)
    w.add_metadata("run", meta)
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                            data=rigblock.file_descriptor_set())
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    for first, valve in ((0, [0, 1, 1]), (3, [1, 300, 0])):
        msg = cls(t_ns=[first, first + 1, first + 2], x_m=[0.1] * 3, p_a_pa=[1e5] * 3,
                  p_b_pa=[1e5] * 3, p_r_pa=[1e5] * 3, p_s_pa=[6e5] * 3, valve=valve)
        w.add_message(channel_id=cid, log_time=first, publish_time=first,
                      data=msg.SerializeToString())
    w.finish()
    run = read_mcap(io.BytesIO(buf.getvalue()))
    assert run.valve.tolist() == [0, 1, 1, 1, 300, 0]
    assert run.t_ns.tolist() == [0, 1, 2, 3, 4, 5]


# --------------------------------------------------------------------------- the fast paths

def _block_file(payloads: list[bytes], *, chunk_size: int = 1 << 20,
                compression=CompressionType.ZSTD) -> bytes:
    """An MCAP block-layout file holding the given RigBlock payloads as messages, in order."""
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, compression=compression)
    w.start(profile="", library="test")
    w.add_metadata("run", synthetic_run(10)[0])
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                            data=rigblock.file_descriptor_set())
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    for i, payload in enumerate(payloads):
        w.add_message(channel_id=cid, log_time=i, publish_time=i, data=payload, sequence=i)
    w.finish()
    return buf.getvalue()


def _swapped(block: dict) -> bytes:
    """A canonical-length RigBlock with fields 2 and 3 written in the other order (legal
    protobuf, same length as encode_block's output, different tag bytes)."""
    data = rigblock.encode_block(block)
    fields, pos = [], 0
    while pos < len(data):
        start = pos
        pos += 1
        n, shift = 0, 0
        while True:
            b = data[pos]
            pos += 1
            n |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                break
        pos += n
        fields.append(data[start:pos])
    fields[1], fields[2] = fields[2], fields[1]
    return b"".join(fields)


def test_runs_of_equal_blocks_and_odd_messages_between_them_read_exactly():
    """Within one chunk: runs of equally laid out messages (copied per run), a message of the
    same length but another field order, one from the protobuf library with a multi-byte
    valve varint, and a short last block all give back exactly what was written."""
    meta, cols = synthetic_run(1500, rng=np.random.default_rng(21))
    cols["valve"] = cols["valve"].astype(np.int64)
    cols["valve"][1140] = 300
    cuts = [0, 100, 200, 300, 400, 500, 600, 700, 800, 900, 1000, 1100, 1200, 1463, 1500]
    payloads = []
    for i, (a, b) in enumerate(zip(cuts, cuts[1:])):
        block = {k: cols[k][a:b] for k in rigblock.FIELD_NAMES}
        if i == 4 or i == 8:
            payloads.append(_swapped(block))
        elif a <= 1140 < b:
            payloads.append(_rigblock_class()(**{k: v.tolist() for k, v in block.items()})
                            .SerializeToString())
        else:
            payloads.append(rigblock.encode_block(block))
    assert len(payloads[4]) == len(payloads[3]) and payloads[4] != payloads[3]
    for threads in (1, 2):
        for chunk_size in (1 << 20, 9_000):
            run = read_mcap(io.BytesIO(_block_file(payloads, chunk_size=chunk_size)),
                            threads=threads)
            assert run.damage == []
            _assert_same(run, cols)
            assert run.valve.dtype == np.int64  # widened for the value 300, as found


def test_a_valve_byte_that_starts_a_longer_varint_in_a_run_is_not_taken_as_a_sample():
    meta, cols = synthetic_run(500, rng=np.random.default_rng(22))
    payloads = [rigblock.encode_block({k: cols[k][a:a + 100] for k in rigblock.FIELD_NAMES})
                for a in range(0, 500, 100)]
    bad = bytearray(payloads[2])
    bad[-2:] = b"\x81\x01"  # the last two valve bytes become one varint (129): 99 values
    payloads[2] = bytes(bad)
    with pytest.raises(InputFileError, match=r"block message 2 .*differ in length: t_ns=100"):
        read_mcap(io.BytesIO(_block_file(payloads)), "odd.mcap")


def _rewrite_chunks(data: bytes, fn) -> bytes:
    """Replace every Chunk record's body with fn(start_time, end_time, usize, crc, compression,
    records) -> (usize, crc, compression, records), records being what the chunk holds."""
    out, pos = bytearray(data[:len(MAGIC)]), len(MAGIC)
    while pos < len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        body = data[pos + 9:pos + 9 + length]
        if op == 0x06:
            t0, t1, usize, crc = struct.unpack_from("<QQQI", body, 0)
            n = struct.unpack_from("<I", body, 28)[0]
            comp = body[32:32 + n].decode()
            records = body[32 + n + 8:]
            usize, crc, comp, records = fn(t0, t1, usize, crc, comp, records)
            body = (struct.pack("<QQQI", t0, t1, usize, crc) + struct.pack("<I", len(comp))
                    + comp.encode() + struct.pack("<Q", len(records)) + records)
        out += struct.pack("<BQ", op, len(body)) + body
        pos += 9 + length
        if op == 0x02:
            out += data[pos:]
            break
    return bytes(out)


def test_zstd_frames_without_a_content_size_and_wrong_declared_sizes():
    import zstandard

    meta, cols = synthetic_run(3000, rng=np.random.default_rng(23))
    plain = block_bytes(meta, cols, samples_per_block=250, chunk_size=20_000,
                        compression="none")
    bare = zstandard.ZstdCompressor(write_content_size=False)
    no_size = _rewrite_chunks(plain, lambda t0, t1, usize, crc, comp, rec:
                              (usize, crc, "zstd", bare.compress(rec)))
    assert zstandard.frame_content_size(bare.compress(b"x" * 100)) == -1
    _assert_same(read_mcap(io.BytesIO(no_size)), cols)

    count = [0]

    def second_chunk_says_more(t0, t1, usize, crc, comp, rec):
        count[0] += 1
        return (usize + 8 if count[0] == 2 else usize), crc, "zstd", zstandard.compress(rec)

    run = read_mcap(io.BytesIO(_rewrite_chunks(plain, second_chunk_says_more)))
    assert len(run.damage) == 1 and "the chunk header says" in run.damage[0]
    assert 0 < run.n_samples < 3000
    idx = np.searchsorted(cols["t_ns"], run.t_ns)
    assert np.array_equal(cols["t_ns"][idx], run.t_ns)
    assert np.array_equal(run.signals["p_s_pa"], cols["p_s_pa"][idx])


def test_pooled_chunk_buffers_never_leak_one_chunk_into_another():
    """Many chunks of different sizes through 2 worker threads and reused buffers, with a
    damaged chunk in the middle: every sample kept is the one written at its time."""
    meta, cols = synthetic_run(20_000, rng=np.random.default_rng(24))
    data = bytearray(block_bytes(meta, cols, samples_per_block=333, chunk_size=40_000))
    chunks = _chunk_offsets(bytes(data))
    assert len(chunks) > 15
    start, end = chunks[len(chunks) // 2]
    data[(start + end) // 2] ^= 0x04
    for threads in (1, 2, 3):
        run = read_mcap(io.BytesIO(bytes(data)), threads=threads)
        assert len(run.damage) == 1 and f"chunk at byte {start}" in run.damage[0]
        idx = np.searchsorted(cols["t_ns"], run.t_ns)
        assert np.array_equal(cols["t_ns"][idx], run.t_ns)
        for name in SIGNALS:
            assert np.array_equal(run.signals[name], cols[name][idx], equal_nan=True), name
        assert np.array_equal(run.valve, cols["valve"][idx])
        assert 20_000 - 2 * 333 * 3 < run.n_samples < 20_000


def test_columns_grown_while_copies_are_pending_hold_every_sample(monkeypatch):
    """The output columns are sized from a bound that holds for every valid file; if they ever
    had to grow (here: a bound made far too small), the copies still running in the worker
    threads and those planned for the chunk at hand land before the columns are replaced."""
    from pipeline.formats import mcap_read

    meta, cols = synthetic_run(12_000, rng=np.random.default_rng(25))
    cuts = np.cumsum(np.tile([0, 60, 60, 23, 60, 17], 500))  # several runs in every chunk
    cuts = cuts[cuts <= 12_000]
    payloads = [rigblock.encode_block({k: cols[k][a:b] for k in rigblock.FIELD_NAMES})
                for a, b in zip(cuts, cuts[1:])]
    n = int(cuts[-1])
    data = _block_file(payloads, chunk_size=30_000)
    monkeypatch.setattr(mcap_read, "_MIN_BLOCK_BYTES_PER_SAMPLE", 10**7)  # capacity 1
    for threads in (1, 2):
        _assert_same(read_mcap(io.BytesIO(data), threads=threads), cols, n)


def _late_channel_file(cols, n_blocks: int, *, bad_block: int | None = None) -> bytes:
    """Chunks of another topic first, then the rig channel (its channel record in a later
    chunk); optionally one rig message that is not a RigBlock."""
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=20_000, compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    w.add_metadata("run", synthetic_run(10)[0])
    other = w.register_channel(topic="/camera/notes", message_encoding="json", schema_id=0)
    for i in range(300):
        w.add_message(channel_id=other, log_time=i, publish_time=i, data=b'{"n": %d}' % i)
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                            data=rigblock.file_descriptor_set())
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    per = len(cols["t_ns"]) // n_blocks
    for b in range(n_blocks):
        block = {k: cols[k][b * per:(b + 1) * per] for k in rigblock.FIELD_NAMES}
        data = b"\x0a\xff" if b == bad_block else rigblock.encode_block(block)
        w.add_message(channel_id=cid, log_time=int(block["t_ns"][0]),
                      publish_time=int(block["t_ns"][0]), data=data, sequence=b)
    w.finish()
    return buf.getvalue()


def test_chunks_read_before_the_rig_channel_is_known_and_errors_in_worker_threads():
    """Worker threads hand each chunk's copies back and forth with the reader: chunks that
    come before the rig channel's record, and an error that stops the read half-way, must
    neither lose samples nor leave a worker waiting (the read would then never return)."""
    import threading

    meta, cols = synthetic_run(6000, rng=np.random.default_rng(26))
    data = _late_channel_file(cols, 40)
    assert len(_chunk_offsets(data)) > 10
    # without the summary section (cut after the last chunk) no channel is known up front
    summary_cut = data[:_chunk_offsets(data)[-1][1]]
    for threads in (1, 2, 3):
        for file in (data, summary_cut):
            run = read_mcap(io.BytesIO(file), threads=threads)
            _assert_same(run, cols, 6000)
            assert any("other channels ignored: /camera/notes" in n for n in run.notes)
    bad = _late_channel_file(cols, 40, bad_block=25)
    bad = bad[:_chunk_offsets(bad)[-1][1]]
    for threads in (1, 2, 3):
        outcome = []

        def read():
            try:
                read_mcap(io.BytesIO(bad), threads=threads)
            except InputFileError as exc:
                outcome.append(str(exc))

        t = threading.Thread(target=read, daemon=True)
        t.start()
        t.join(60)
        assert not t.is_alive(), f"threads={threads}: the read hangs"
        assert outcome and "block message 25" in outcome[0], outcome
    assert threading.active_count() < 10


def test_the_reader_gives_the_same_run_with_one_and_two_threads():
    """Chunks are decompressed in worker threads or in the reader's; damaged chunks are found
    either way. (Was: with and without the system libzstd, whose ctypes binding is gone.)"""
    meta, cols = synthetic_run(8000, rng=np.random.default_rng(27))
    data = bytearray(block_bytes(meta, cols, samples_per_block=250, chunk_size=30_000))
    chunks = _chunk_offsets(bytes(data))
    start, end = chunks[3]
    data[(start + end) // 2] ^= 0x10
    runs = [read_mcap(io.BytesIO(bytes(data)), threads=t) for t in (1, 2, 3)]
    a = runs[0]
    for run in runs:
        assert len(run.damage) == 1 and f"chunk at byte {start}" in run.damage[0]
        assert np.array_equal(run.t_ns, a.t_ns) and np.array_equal(run.valve, a.valve)
        for name in SIGNALS:
            assert np.array_equal(run.signals[name], a.signals[name], equal_nan=True)
    assert 8000 - 2 * 250 * 4 < runs[0].n_samples < 8000


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_chunks_placed_by_workers_and_by_the_reader_interleave_exactly(seed):
    """Worker threads place the chunks whose messages all take the fast path; the reader
    places the others (odd encodings, a valve value that widens the column, a damaged chunk)
    in between. Whatever the mix and the number of threads, every sample lands where a
    one-thread read puts it."""
    rng = np.random.default_rng(seed)
    meta, cols = synthetic_run(24_000, rng=rng)
    cols["valve"] = cols["valve"].astype(np.int64)
    cuts = np.arange(0, 24_001, 200)
    wide = int(rng.integers(5_000, 20_000))
    cols["valve"][wide] = 300
    payloads = []
    for a, b in zip(cuts, cuts[1:]):
        block = {k: cols[k][a:b] for k in rigblock.FIELD_NAMES}
        r = rng.random()
        if a <= wide < b:
            payloads.append(_rigblock_class()(**{k: v.tolist() for k, v in block.items()})
                            .SerializeToString())
        elif r < 0.05:
            payloads.append(_swapped(block))
        else:
            payloads.append(rigblock.encode_block(block))
    data = bytearray(_block_file(payloads, chunk_size=int(rng.integers(12_000, 40_000))))
    chunks = _chunk_offsets(bytes(data))
    assert len(chunks) > 20
    start, end = chunks[int(rng.integers(1, len(chunks) - 1))]
    data[(start + end) // 2] ^= 0x20  # one damaged chunk: skipped, the rest kept
    one = read_mcap(io.BytesIO(bytes(data)), threads=1)
    assert len(one.damage) == 1 and one.valve.dtype == np.int64
    idx = np.searchsorted(cols["t_ns"], one.t_ns)
    assert np.array_equal(cols["t_ns"][idx], one.t_ns)
    for name in SIGNALS:
        assert np.array_equal(one.signals[name], cols[name][idx], equal_nan=True)
    for threads in (2, 3):
        run = read_mcap(io.BytesIO(bytes(data)), threads=threads)
        assert run.damage == one.damage and run.n_samples == one.n_samples
        assert np.array_equal(run.t_ns, one.t_ns) and np.array_equal(run.valve, one.valve)
        for name in SIGNALS:
            assert np.array_equal(run.signals[name], one.signals[name], equal_nan=True)


# --------------------------------------------------------------------------- spec cases (issue 17)

def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of every top-level record, magic excluded."""
    pos, out = len(MAGIC), []
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, pos + 9 + length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def _raw_record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _official_block_columns(data: bytes) -> dict[str, np.ndarray]:
    """The official reader (log-time order) + rigblock.decode_block of each message."""
    got = {k: [] for k in rigblock.FIELD_NAMES}
    for _, _, message in make_reader(io.BytesIO(data)).iter_messages(
            topics=[rigblock.CHANNEL_TOPIC], log_time_order=True):
        block = decode_block(message.data)
        for k in got:
            got[k].append(block[k])
    return {k: np.concatenate(v) for k, v in got.items()}


def _blocks(cols, per: int) -> list[dict]:
    n = cols["t_ns"].size
    return [{k: cols[k][a:a + per] for k in rigblock.FIELD_NAMES} for a in range(0, n, per)]


@pytest.mark.parametrize("where", ["between chunks", "before the metadata", "unchunked"])
def test_private_opcodes_are_skipped_not_damage(where):
    meta, cols = synthetic_run(3000, rng=np.random.default_rng(31))
    if where == "unchunked":
        buf = io.BytesIO()
        w = Writer(buf, use_chunking=False)
        w.start(profile="", library="test")
        w.add_metadata("run", meta)
        sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                                data=rigblock.file_descriptor_set())
        cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                                 schema_id=sid)
        for b in _blocks(cols, 250):
            w.add_message(channel_id=cid, log_time=int(b["t_ns"][0]),
                          publish_time=int(b["t_ns"][0]), data=rigblock.encode_block(b))
        w.finish()
        data = buf.getvalue()
        at = [s for op, s, _ in _records(data) if op == 0x05][0]  # before the first message
    else:
        data = block_bytes(meta, cols, samples_per_block=250, chunk_size=20_000)
        recs = _records(data)
        at = ([s for op, s, _ in recs if op == 0x06][2] if where == "between chunks"
              else [s for op, s, _ in recs if op == 0x0C][0])
    private = _raw_record(0x80, b"vendor data \x06\x00\xff" * 5) + _raw_record(0xFF, b"")
    run = read_mcap(io.BytesIO(data[:at] + private + data[at:]), "p.mcap")
    assert run.damage == [] and run.recovered_fraction == 1.0 and run.meta == meta
    _assert_same(run, cols)


def test_json_messages_with_line_breaks_are_read():
    meta, cols = synthetic_run(600, rng=np.random.default_rng(32))
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=8_000)
    w.start()
    w.add_metadata("run", meta)
    sid = w.register_schema(name="aircap.RigSample", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/rig/sample", message_encoding="json", schema_id=sid,
                             metadata={"pressure_reference": "absolute"})
    for i in range(600):
        msg = {k: float(cols[k][i]) for k in SIGNALS} | {"valve": int(cols["valve"][i])}
        text = (json.dumps(msg, indent=2) if i % 3 == 0 else json.dumps(msg) + "\n" if i % 3 == 1
                else json.dumps(msg).replace(", ", ",\r\n"))
        w.add_message(channel_id=cid, log_time=int(cols["t_ns"][i]),
                      publish_time=int(cols["t_ns"][i]), data=text.encode())
    w.finish()
    run = read_mcap(io.BytesIO(buf.getvalue()))
    assert run.damage == []
    _assert_same(run, cols)


@pytest.mark.parametrize("layout", ["block", "sample"])
def test_messages_out_of_log_time_order_in_a_chunk_come_out_in_log_time_order(layout):
    meta, cols = synthetic_run(2000, rng=np.random.default_rng(33))
    rng = np.random.default_rng(34)
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=30_000)
    w.start()
    w.add_metadata("run", meta)
    if layout == "block":
        sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                                data=rigblock.file_descriptor_set())
        cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                                 schema_id=sid)
        msgs = [(int(b["t_ns"][0]), rigblock.encode_block(b)) for b in _blocks(cols, 50)]
    else:
        sid = w.register_schema(name="aircap.RigSample", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/rig/sample", message_encoding="json", schema_id=sid,
                                 metadata={"pressure_reference": "absolute"})
        msgs = [(int(cols["t_ns"][i]), json.dumps(
            {k: float(cols[k][i]) for k in SIGNALS} | {"valve": int(cols["valve"][i])}).encode())
            for i in range(2000)]
    for group in range(0, len(msgs), 8):  # shuffled within groups that share a chunk
        part = msgs[group:group + 8]
        for j in rng.permutation(len(part)):
            w.add_message(channel_id=cid, log_time=part[j][0], publish_time=part[j][0],
                          data=part[j][1])
    w.finish()
    data = buf.getvalue()
    run = read_mcap(io.BytesIO(data))
    assert run.damage == []
    _assert_same(run, cols)
    if layout == "block":  # as the official reader gives them, bit for bit
        official = _official_block_columns(data)
        for k in rigblock.FIELD_NAMES:
            got = run.t_ns if k == "t_ns" else run.valve if k == "valve" else run.signals[k]
            assert np.array_equal(got, official[k], equal_nan=True), k


def test_loose_messages_followed_by_chunks_stay_in_file_and_log_order():
    meta, cols = synthetic_run(3000, rng=np.random.default_rng(35))
    blocks = _blocks(cols, 100)

    def file(use_chunking, part):
        buf = io.BytesIO()
        w = Writer(buf, use_chunking=use_chunking, chunk_size=10_000)
        w.start()
        w.add_metadata("run", meta)
        sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                                data=rigblock.file_descriptor_set())
        cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                                 schema_id=sid)
        for b in part:
            w.add_message(channel_id=cid, log_time=int(b["t_ns"][0]),
                          publish_time=int(b["t_ns"][0]), data=rigblock.encode_block(b))
        w.finish()
        return buf.getvalue()

    loose, chunked = file(False, blocks[:10]), file(True, blocks[10:])
    head = [r for r in _records(loose) if r[0] == 0x0F][0][1]  # up to the loose DataEnd
    tail = [r for r in _records(chunked) if r[0] == 0x06]
    data = (loose[:head] + b"".join(chunked[s:e] for _, s, e in tail)
            + _raw_record(0x0F, b"\x00" * 4) + _raw_record(0x02, b"\x00" * 20) + MAGIC)
    run = read_mcap(io.BytesIO(data))
    assert run.damage == []
    _assert_same(run, cols)


def _descriptor(numbers: dict[str, int], types: dict[str, int] | None = None) -> bytes:
    fdp = descriptor_pb2.FileDescriptorProto(name="other/rig.proto", package="aircap",
                                             syntax="proto3")
    msg = fdp.message_type.add(name="RigBlock")
    for _, name, _, ftype in rigblock.FIELDS:
        if name in numbers:
            msg.field.add(name=name, number=numbers[name], type=(types or {}).get(name, ftype),
                          label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED)
    return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


def _file_with_descriptor(meta, cols, fds: bytes) -> bytes:
    pool = descriptor_pool.DescriptorPool()
    for fdp in descriptor_pb2.FileDescriptorSet.FromString(fds).file:
        pool.Add(fdp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(rigblock.SCHEMA_NAME))
    names = {f.name for f in cls.DESCRIPTOR.fields}
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    w.add_metadata("run", meta)
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf", data=fds)
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    for b in _blocks(cols, 200):
        msg = cls(**{k: v.tolist() for k, v in b.items() if k in names})
        w.add_message(channel_id=cid, log_time=int(b["t_ns"][0]), publish_time=int(b["t_ns"][0]),
                      data=msg.SerializeToString())
    w.finish()
    return buf.getvalue()


def test_schema_is_read_by_the_files_own_field_numbers_or_rejected_naming_the_mismatch():
    meta, cols = synthetic_run(1000, rng=np.random.default_rng(36))
    numbers = {name: number for number, name, _, _ in rigblock.FIELDS}
    swapped = dict(numbers, x_m=3, p_a_pa=2, valve=12)
    run = read_mcap(io.BytesIO(_file_with_descriptor(meta, cols, _descriptor(swapped))))
    _assert_same(run, cols)
    T = descriptor_pb2.FieldDescriptorProto
    as_float = _descriptor(numbers, {"x_m": T.TYPE_FLOAT})
    with pytest.raises(InputFileError, match=r"field x_m \(number 2\) is LABEL_REPEATED "
                                             r"TYPE_FLOAT; expected repeated TYPE_DOUBLE"):
        read_mcap(io.BytesIO(_file_with_descriptor(meta, cols, as_float)), "f.mcap")
    no_valve = _descriptor({k: v for k, v in numbers.items() if k != "valve"})
    with pytest.raises(InputFileError, match="schema aircap.RigBlock has no field valve"):
        read_mcap(io.BytesIO(_file_with_descriptor(meta, cols, no_valve)), "f.mcap")


def test_chunks_with_extra_trailing_fields_and_of_two_zstd_frames_are_read():
    import zstandard

    meta, cols = synthetic_run(3000, rng=np.random.default_rng(37))
    plain = block_bytes(meta, cols, samples_per_block=250, chunk_size=20_000, compression="none")

    def rewrite(data, fn, extra=b""):
        out = bytearray(data[:len(MAGIC)])
        for op, s, e in _records(data):
            body = data[s + 9:e]
            if op == 0x06:
                t0, t1, usize, crc = struct.unpack_from("<QQQI", body, 0)
                records = body[32 + struct.unpack_from("<I", body, 28)[0] + 8:]
                comp, packed = fn(records)
                body = (struct.pack("<QQQI", t0, t1, usize, crc) + struct.pack("<I", len(comp))
                        + comp.encode() + struct.pack("<Q", len(packed)) + packed + extra)
            out += _raw_record(op, body)
        return bytes(out + MAGIC)

    def two_frames(rec):
        half = len(rec) // 2
        return "zstd", zstandard.compress(rec[:half]) + zstandard.compress(rec[half:])

    for data in (rewrite(plain, lambda rec: ("zstd", zstandard.compress(rec)), b"\x01" * 13),
                 rewrite(plain, two_frames)):
        run = read_mcap(io.BytesIO(data))
        assert run.damage == [], run.damage
        _assert_same(run, cols)


def test_conformance_style_files_with_other_topics_are_rejected_cleanly():
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=100)
    w.start(profile="ros1", library="conformance")
    sid = w.register_schema(name="Example", encoding="c", data=b"\x01\x02")
    cid = w.register_channel(topic="example", message_encoding="a", schema_id=sid,
                             metadata={"foo": "bar"})
    w.add_attachment(log_time=2, create_time=1, name="myFile", media_type="app", data=b"\x01")
    w.add_metadata("myMetadata", {"foo": "bar"})
    for i in range(3):
        w.add_message(channel_id=cid, log_time=i, publish_time=i, data=b"\x01\x02\x03", sequence=i)
    w.finish()
    with pytest.raises(InputFileError, match=r"no /rig/block or /rig/sample channel .*example"):
        read_mcap(io.BytesIO(buf.getvalue()), "conf.mcap")


# --------------------------------------------------------------------------- hostile input (issue 13)

def _zeros_frame(n: int, *, content_size: bool = True) -> bytes:
    """A zstd frame of n zero bytes, compressed without holding them."""
    import zstandard

    cobj = zstandard.ZstdCompressor(write_content_size=content_size).compressobj(
        size=n if content_size else -1)
    zeros, out = bytes(2**20), []
    for _ in range(n // len(zeros)):
        out.append(cobj.compress(zeros))
    return b"".join(out) + cobj.compress(bytes(n % len(zeros))) + cobj.flush()


def _bomb_file(cols, meta, bombs: dict[int, tuple[int, bytes]]) -> bytes:
    """A block file whose chunk i is replaced by (declared uncompressed size, zstd data)."""
    data = block_bytes(meta, cols, samples_per_block=250, chunk_size=20_000)
    count = [-1]

    def fn(t0, t1, usize, crc, comp, rec):
        count[0] += 1
        return bombs[count[0]] if count[0] in bombs else (usize, crc, comp, rec)

    return _rewrite_chunks(data, lambda t0, t1, usize, crc, comp, rec: (
        lambda r: (r[0], crc if len(r) == 4 else 0, "zstd", r[-1]))(fn(t0, t1, usize, crc, comp, rec)))


def test_one_chunk_with_a_huge_declared_size_is_skipped_not_the_file():
    meta, cols = synthetic_run(5000, rng=np.random.default_rng(38))
    data = _bomb_file(cols, meta, {2: (2**40, b"\x28\xb5\x2f\xfd" + bytes(20))})
    run = read_mcap(io.BytesIO(data), "huge.mcap")
    assert len(run.damage) == 1 and "mcap_max_chunk_bytes" in run.damage[0]
    assert 3000 < run.n_samples < 5000
    idx = np.searchsorted(cols["t_ns"], run.t_ns)
    assert np.array_equal(run.signals["p_a_pa"], cols["p_a_pa"][idx])
    assert 0.5 < run.recovered_fraction < 1.0  # sized by its bytes, not by 2**40


def test_zstd_bombs_stay_within_the_limits():
    import tracemalloc

    from pipeline.formats.mcap_read import McapLimits

    meta, cols = synthetic_run(5000, rng=np.random.default_rng(39))
    big = 256 * 2**20
    bombs = {1: (big, _zeros_frame(big)),                        # honest header, over the limit
             2: (1000, _zeros_frame(big)),                       # the frame says more
             3: (1000, _zeros_frame(big, content_size=False))}   # no size in the frame
    data = _bomb_file(cols, meta, bombs)
    assert len(data) < 200_000
    tracemalloc.start()
    run = read_mcap(io.BytesIO(data), "bomb.mcap", threads=2)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 32 * 2**20, peak
    assert len(run.damage) == 3 and "mcap_max_chunk_bytes" in run.damage[0]
    assert all("the chunk header says 1000" in d for d in run.damage[1:])
    assert run.recovered_fraction > 0.5  # the bomb over the limits is sized by its bytes
    # chunks within the per-chunk limit still stop at the total allowed for the file
    ratio = _bomb_file(cols, meta, {i: (8 * 2**20, _zeros_frame(8 * 2**20)) for i in (1, 2, 3)})
    limits = McapLimits(max_chunk_bytes=16 * 2**20, max_decompressed_ratio=20.0)
    run = read_mcap(io.BytesIO(ratio), "ratio.mcap", limits=limits)
    assert sum("mcap_max_decompressed_ratio=20" in d for d in run.damage) == 3
    assert 3000 <= run.n_samples < 5000
    assert run.recovered_fraction > 0.5  # sized by their bytes, not by what they declare


def test_garbage_that_looks_like_a_chunk_costs_only_its_bytes():
    meta, cols = synthetic_run(1501, rng=np.random.default_rng(40))
    data = block_bytes(meta, cols, samples_per_block=100, chunk_size=10_000)
    at = _chunk_offsets(data)[2][0]
    fake = b"\x06" + struct.pack("<Q", 10**12) + struct.pack("<QQQI", 0, 0, 2**50, 7) + b"\x00" * 8
    run = read_mcap(io.BytesIO(data[:at] + fake + data[at:]), "fake.mcap")
    assert len(run.damage) == 1 and "unreadable data" in run.damage[0]
    assert run.n_samples == 1501
    _assert_same(run, cols)
    assert run.recovered_fraction > 0.99
