"""Reading rig logs in MCAP (block and sample layouts) into a `LogRun`, with salvage.

Records are parsed by mcap's own record classes (`mcap.records`: Header, Schema, Channel,
Metadata, Message, Chunk, DataEnd, Footer read from the file's bytes), chunks decompressed with
zstandard / lz4 as mcap does and checked against their CRC (zlib). What is written here is
what mcap's readers cannot do:

- salvage: the record framing is walked here, so that a truncated file gives back every
  complete chunk before the damage, a chunk that fails its CRC or does not decompress is
  skipped while the chunks around it are kept, and unreadable bytes in the middle of a file
  are passed by resynchronizing on the next plausible Chunk record (`_resync`); every skipped
  part is listed and sized (`_lost_samples`);
- bounds: a chunk is decompressed only into as many bytes as its header declares, and only if
  that is within `McapLimits` (params.yaml `ingest:`), so a zstd bomb cannot take the memory
  (mcap's `get_chunk_data_stream` trusts a frame's own content size);
- speed: the messages of a decompressed chunk are indexed by one loop over the record headers
  (mcap's `breakup_chunk` makes a Message object per record: 25 s for one hour of the sample
  layout) and RigBlock fields are taken as arrays (`rigblock.decode_block`).

Messages come out in log-time order, ties in file order (as mcap's readers with
log_time_order=True): for a file written in order this is file order. Opcodes 0x80-0xFF
(private records) and index/summary records are skipped; other opcodes the spec does not
define are taken as damage.

Raises `InputFileError` (naming the file and the problem) when nothing usable can be read:
not an MCAP file, no rig channel, a schema that does not match, a malformed message.
"""
from __future__ import annotations

import io
import json
import struct
import threading
import zlib
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema

from pipeline.errors import InputFileError
from pipeline.formats import mcap_sample, rigblock
from pipeline.formats.logrun import SIGNALS, LogRun, p_atm_from_meta

MAGIC = b"\x89MCAP0\r\n"
DEFAULT_THREADS = 2
RIG_TOPICS = (rigblock.CHANNEL_TOPIC, mcap_sample.CHANNEL_TOPIC)
decode_block = rigblock.decode_block  # the RigBlock column decode (tests and callers)

_REC = struct.Struct("<BQ")
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")        # channel id, sequence, log time, publish time
_CHUNK_USIZE = 16                          # offset of uncompressed_size in a Chunk body
_NAMES = {op.value: op.name.title().replace("_", "") for op in Opcode}
_PARSED = {Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
           Opcode.CHUNK: Chunk.read, Opcode.METADATA: Metadata.read,
           Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read}
_PRIVATE = 0x80  # opcodes from here up are private records (spec): skipped
# Every sample takes at least this many bytes of a chunk in the block layout (six 8-byte
# values and a valve byte), and a sample-layout message record at least 33: the output
# columns are allocated for the bound; pages never written cost no memory.
_MIN_BLOCK_BYTES_PER_SAMPLE = 49
_MIN_SAMPLE_RECORD_BYTES = 33
_AHEAD_BYTES = 64 * 2**20  # decompressed chunks in flight at most (threads > 1)


@dataclass(frozen=True)
class McapLimits:
    """Bounds on what a file may make the reader allocate (params.yaml `ingest:`).

    max_chunk_bytes : a chunk whose declared uncompressed size is larger is skipped as damage.
    max_decompressed_ratio : chunks are decompressed until their declared sizes add up to this
        many times the file's size; later chunks are skipped as damage.
    """

    max_chunk_bytes: int = 64 * 2**20
    max_decompressed_ratio: float = 50.0


class _Malformed(Exception):
    """A record inside a chunk does not parse (internal; the chunk becomes damage)."""


@dataclass
class _Walk:
    """What one pass over the file's records found, in file order."""

    path: str
    size: int
    meta: dict[str, str] | None = None
    meta_records: int = 0
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    items: list = field(default_factory=list)  # (offset, Chunk | Message) in file order
    damage: list[str] = field(default_factory=list)
    lost_bytes: int = 0          # file bytes of damaged parts with no plausible declared size
    lost_uncompressed: int = 0   # declared uncompressed size of damaged chunks
    chunk_declared: int = 0      # declared bytes of the chunks whose size is within the limits
    bound: float = 0.0           # decompressed bytes allowed (limits x file size)
    crc_missing: int = 0


# --------------------------------------------------------------------------- the record walk

def _chunk_frame(buf, pos: int, end: int, limits: McapLimits):
    """The declared uncompressed size of the Chunk record at `pos` if its header is plausible
    (known compression, its data inside its record, a size within the limits), else None.
    The record may run past `end` (a truncated chunk)."""
    length = _U64.unpack_from(buf, pos + 1)[0]
    body = pos + 9
    if length < 40 or body + 32 > end:
        return None
    usize = _U64.unpack_from(buf, body + _CHUNK_USIZE)[0]
    n = _U32.unpack_from(buf, body + 28)[0]
    if n > 4 or body + 40 + n > end or bytes(buf[body + 32:body + 32 + n]) not in (
            b"", b"zstd", b"lz4") or usize > limits.max_chunk_bytes:
        return None
    data_length = _U64.unpack_from(buf, body + 32 + n)[0]
    return usize if 32 + n + 8 + data_length <= length else None


def _resync(buf, pos: int, end: int, limits: McapLimits) -> int | None:
    """The next offset >= pos that starts a plausible, complete Chunk record, or None."""
    while True:
        pos = buf.find(b"\x06", pos, end)
        if pos < 0 or pos + 49 > end:
            return None
        if (pos + 9 + _U64.unpack_from(buf, pos + 1)[0] <= end
                and _chunk_frame(buf, pos, end, limits) is not None):
            return pos
        pos += 1


def _damaged(w: _Walk, buf, pos: int, op: int, length: int, limits: McapLimits) -> int | None:
    """Record the damage at `pos` (a record past the end, or an opcode the spec does not
    define); return where reading resumes, or None."""
    end = len(buf)
    nxt = _resync(buf, pos + 1, end, limits)
    usize = _chunk_frame(buf, pos, end, limits) if op == Opcode.CHUNK else None
    if usize is not None:
        w.lost_uncompressed += usize
    elif op not in _NAMES or op == Opcode.CHUNK:
        # unknown bytes may have held chunks; a cut index or summary record held none
        w.lost_bytes += (end if nxt is None else nxt) - pos
    what = _NAMES.get(op, f"unknown opcode 0x{op:02x}")
    if nxt is None:
        if pos + 9 + length > end and op in _NAMES:
            w.damage.append(f"truncated at byte {end} inside a {what} record that starts at "
                            f"byte {pos} and needs {length} bytes")
        else:
            w.damage.append(f"unreadable data from byte {pos} to the end ({what})")
    else:
        w.damage.append(f"unreadable data at bytes {pos}..{nxt} ({what}); resumed at the next "
                        "chunk")
    return nxt


def _walk(buf: bytes, path: str, limits: McapLimits) -> _Walk:
    if not buf.startswith(MAGIC):
        raise InputFileError(path, "not an MCAP file (the first 8 bytes are not the MCAP magic)")
    w = _Walk(path, len(buf), bound=limits.max_decompressed_ratio * len(buf))
    end, pos, in_summary, complete = len(buf), len(MAGIC), False, False
    bio = io.BytesIO(buf)
    while pos < end:
        if pos + 9 > end:
            w.damage.append(f"truncated at byte {end}: {end - pos} byte(s) of a record header")
            w.lost_bytes += end - pos
            break
        op, length = _REC.unpack_from(buf, pos)
        body, stop = pos + 9, pos + 9 + length
        if stop > end or not (op in _NAMES or op >= _PRIVATE):
            pos = _damaged(w, buf, pos, op, length, limits)
            if pos is None:
                break
            continue
        if op not in _PARSED and op != Opcode.MESSAGE:  # private, index and summary records
            pos = stop
            continue
        bio.seek(body)
        stream = ReadDataStream(bio)
        try:
            if op == Opcode.MESSAGE:
                if length < _MSG_HEAD.size:
                    raise ValueError(f"{length} bytes, shorter than a message header")
                record = Message.read(stream, length)
            else:
                record = _PARSED[op](stream)
            if stream.count > length:
                raise ValueError(f"its fields need {stream.count} bytes of its {length}")
        except (EndOfFile, struct.error, ValueError) as exc:  # UnicodeDecodeError included
            w.damage.append(f"malformed {_NAMES[op]} record at byte {pos}: "
                            f"{exc or type(exc).__name__}")
            w.lost_bytes += stop - pos
            pos = stop
            continue
        if isinstance(record, Footer):
            complete = buf[stop:stop + len(MAGIC)] == MAGIC
            if not complete:
                w.damage.append(f"footer at byte {pos} is not followed by the closing magic")
            break
        if isinstance(record, Schema):
            w.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            w.channels.setdefault(record.id, record)
        elif isinstance(record, DataEnd):
            in_summary = True
        elif in_summary:
            pass  # chunks, messages and metadata belong to the data section
        elif isinstance(record, Chunk):
            w.items.append((pos, record))
            if record.uncompressed_size <= limits.max_chunk_bytes:  # a plausible size
                w.chunk_declared += record.uncompressed_size
        elif isinstance(record, Message):
            w.items.append((pos, record))
        elif isinstance(record, Metadata) and record.name == "run":
            w.meta_records += 1
            if w.meta is None:
                w.meta = dict(record.metadata)
        pos = stop
    if not complete and not w.damage:
        w.damage.append(f"file ends at byte {end} without a footer (truncated or still being "
                        "written)")
    return w


# --------------------------------------------------------------------------- chunks

_local = threading.local()


def _zstd(data: bytes, usize: int) -> bytes:
    import zstandard

    dctx = getattr(_local, "zstd", None)
    if dctx is None:
        dctx = _local.zstd = zstandard.ZstdDecompressor()
    if zstandard.frame_content_size(data) == usize:  # one frame of the declared size
        return dctx.decompress(data)
    # no content size in the frame header, a wrong one, or several frames: at most one byte
    # more than declared (so that more is seen, never allocated)
    return dctx.stream_reader(data, read_across_frames=True).read(usize + 1)


def _open_chunk(chunk: Chunk) -> tuple[bytes | None, str | None]:
    """Decompress and CRC-check one chunk: (records, None) or (None, problem). Runs in a
    worker thread; every failure is returned as a value."""
    usize = chunk.uncompressed_size
    try:
        if chunk.compression == "zstd":
            out = _zstd(chunk.data, usize)
        elif chunk.compression == "lz4":
            import lz4.frame
            out = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=usize + 1)
        elif chunk.compression == "":
            out = chunk.data
        else:
            return None, f"has unknown compression {chunk.compression!r}"
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError: a damaged chunk
        return None, f"does not decompress ({type(exc).__name__}: {exc})"
    if len(out) != usize:
        return None, f"decompresses to {len(out)} bytes; the chunk header says {usize}"
    if chunk.uncompressed_crc and zlib.crc32(out) != chunk.uncompressed_crc:
        return None, "fails its CRC check"
    return out, None


class _OverLimits(str):
    """A chunk's problem that is its size over the limits: its declared size is not trusted,
    so its loss is counted by its compressed bytes. A type, not a test on the text."""


_OVER_LIMITS = "is over the limits: it "


def _within_limits(w: _Walk, chunk: Chunk, limits: McapLimits, total: int) -> str | None:
    usize = chunk.uncompressed_size
    if usize > limits.max_chunk_bytes:
        return _OverLimits(f"{_OVER_LIMITS}declares {usize} bytes uncompressed, more than "
                           f"ingest.mcap_max_chunk_bytes={limits.max_chunk_bytes}")
    if total + usize > limits.max_decompressed_ratio * w.size:
        return _OverLimits(f"{_OVER_LIMITS}would bring the decompressed total to {total + usize} "
                           f"bytes, more than ingest.mcap_max_decompressed_ratio="
                           f"{limits.max_decompressed_ratio:g} x the file's {w.size} bytes")
    return None


def _opened(w: _Walk, limits: McapLimits, threads: int):
    """Yield (offset, item, records, problem) for every chunk and loose message, in file
    order; with threads > 1, chunks are decompressed ahead in a thread pool (at most
    4 x threads chunks and _AHEAD_BYTES of declared sizes in flight). A chunk over the limits
    is not decompressed; its problem is an _OverLimits."""
    pool = ThreadPoolExecutor(threads) if threads > 1 else None
    total = ahead = 0
    queue: deque = deque()
    try:
        for offset, item in w.items:
            work = problem = None
            if isinstance(item, Chunk):
                problem = _within_limits(w, item, limits, total)
                if problem is None:
                    total += item.uncompressed_size
                    ahead += item.uncompressed_size
                    work = pool.submit(_open_chunk, item) if pool else _open_chunk(item)
            queue.append((offset, item, work, problem))
            while queue and (pool is None or ahead > _AHEAD_BYTES or len(queue) > 4 * threads):
                yield _result(queue.popleft())
                ahead = sum(q[1].uncompressed_size for q in queue if q[2] is not None)
        while queue:
            yield _result(queue.popleft())
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _result(entry):
    offset, item, work, problem = entry
    if work is None:
        return offset, item, None, problem
    return (offset, item, *(work.result() if isinstance(work, Future) else work))


def _index(records: bytes, w: _Walk):
    """(channel ids, log times, starts, stops) of the messages in a chunk's records, as
    arrays; schemas and channels found there go into w (the spec puts them before the
    messages that use them). One loop over the record headers; the message headers are
    gathered with numpy."""
    end, pos, at = len(records), 0, []
    unpack, append, message = _REC.unpack_from, at.append, Opcode.MESSAGE
    while pos < end:
        op, length = unpack(records, pos)
        if op == message:
            if length < _MSG_HEAD.size:
                raise _Malformed(f"a message at offset {pos} is shorter than its header")
            append(pos)
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            stream = ReadDataStream(io.BytesIO(records[pos + 9:pos + 9 + length]))
            try:
                rec = _PARSED[op](stream)
            except (EndOfFile, struct.error, ValueError) as exc:
                raise _Malformed(f"{_NAMES[op]} at offset {pos}: {exc or type(exc).__name__}")
            (w.schemas if op == Opcode.SCHEMA else w.channels).setdefault(rec.id, rec)
        pos += 9 + length
    if pos != end:
        raise _Malformed(f"the last record runs {pos - end} bytes past the chunk end")
    at = np.asarray(at, np.int64)
    raw = np.frombuffer(records, np.uint8)
    head = raw[at[:, None] + np.arange(1, 9 + _MSG_HEAD.size)]  # length, then message header
    lengths = head[:, :8].copy().view("<u8")[:, 0].astype(np.int64)
    cids = head[:, 8:10].copy().view("<u2")[:, 0]
    logs = head[:, 14:22].copy().view("<u8")[:, 0]
    return cids, logs, at + 9 + _MSG_HEAD.size, at + 9 + lengths


# --------------------------------------------------------------------------- layouts

_FOREIGN = ("; another schema on the rig's topic is read through a rig profile naming its "
            "fields (dialect: mcap or ros2; columns: {x_m: {topic: ..., field: ..., unit: m}, "
            "...}; docs/ingest.md, 'Your own exports')")


def _layout(w: _Walk, cid: int) -> "_BlockSink | _SampleSink":
    """The sink for the rig channel `cid`; raises InputFileError if its schema or encoding
    does not match."""
    ch = w.channels[cid]
    schema = w.schemas.get(ch.schema_id)
    name = schema.name if schema is not None else None
    if ch.topic == rigblock.CHANNEL_TOPIC:
        if ch.message_encoding != "protobuf" or name != rigblock.SCHEMA_NAME:
            raise InputFileError(w.path, f"channel {ch.topic} has message encoding "
                                         f"{ch.message_encoding!r} and schema {name!r}; "
                                         f"expected protobuf {rigblock.SCHEMA_NAME}{_FOREIGN}")
        try:
            numbers = rigblock.field_numbers(schema.data)
        except ValueError as exc:
            raise InputFileError(w.path, f"channel {ch.topic}: {exc}") from None
        return _BlockSink(w, cid, numbers, bytes(schema.data))
    if ch.message_encoding != "json" or name != mcap_sample.SCHEMA_NAME:
        raise InputFileError(w.path, f"channel {ch.topic} has message encoding "
                                     f"{ch.message_encoding!r} and schema {name!r}; expected "
                                     f"json {mcap_sample.SCHEMA_NAME}{_FOREIGN}")
    reference = ch.metadata.get("pressure_reference", "")
    if reference not in mcap_sample.PRESSURE_REFERENCES:
        raise InputFileError(w.path, f"channel {ch.topic} has pressure_reference={reference!r};"
                                     " expected 'absolute' or 'gauge'")
    return _SampleSink(w, cid)


def _rig_channel(w: _Walk) -> int | None:
    found = [cid for cid, ch in w.channels.items() if ch.topic in RIG_TOPICS]
    if len(found) > 1:
        raise InputFileError(w.path, "more than one rig channel: "
                                     + ", ".join(w.channels[c].topic for c in found))
    return found[0] if found else None


def _bound(w: _Walk, per_sample: int) -> int:
    """Samples the file can hold at most: the output columns' capacity."""
    loose = sum(len(i.data) + _MSG_HEAD.size for _, i in w.items if isinstance(i, Message))
    return int(min(w.chunk_declared, w.bound) + loose) // per_sample + 1


class _Sink:
    """Output columns in file order, with every message's (log time, rows) for the final
    log-time order."""

    def __init__(self, w: _Walk, cid: int, capacity: int, valve_dtype):
        self.w, self.cid, self.count, self.k = w, cid, 0, 0
        # compressed and uncompressed bytes of the chunks that held rig messages: the bytes
        # per sample and compression ratio of the lost-sample estimate
        self.good_compressed = self.good_uncompressed = 0
        self.out = {"t_ns": np.empty(capacity, np.int64),
                    **{name: np.empty(capacity, np.float64) for name in SIGNALS},
                    "valve": np.empty(capacity, valve_dtype)}
        self.log_times: list = []    # arrays: every message's log time, and its rows
        self.counts: list = []

    def _grow(self, need: int) -> None:
        capacity = len(self.out["t_ns"])
        if need > capacity:  # not for a valid file: the capacity is a bound
            capacity = max(need, 2 * capacity)
            for name, col in self.out.items():
                grown = np.empty(capacity, col.dtype)
                grown[:self.count] = col[:self.count]
                self.out[name] = grown

    def finish(self) -> dict[str, np.ndarray]:
        """The columns, rows in log-time order of their messages (ties in file order)."""
        cols = {name: col[:self.count] for name, col in self.out.items()}
        if not self.log_times:
            return cols
        log = np.concatenate(self.log_times)
        if log.size < 2 or np.all(log[1:] >= log[:-1]):
            return cols
        counts = np.concatenate(self.counts)
        order = np.argsort(log, kind="stable")
        starts = np.cumsum(counts) - counts
        lengths = counts[order]
        rows = np.repeat(starts[order] - (np.cumsum(lengths) - lengths), lengths)
        rows += np.arange(rows.size)
        return {name: col[rows] for name, col in cols.items()}


class _BlockSink(_Sink):
    """Each block message's packed fields copied once into the output columns."""

    def __init__(self, w: _Walk, cid: int, numbers: dict[int, str], descriptor_set: bytes):
        super().__init__(w, cid, _bound(w, _MIN_BLOCK_BYTES_PER_SAMPLE), np.uint8)
        self.numbers, self.descriptor_set = numbers, descriptor_set
        self.layout = "mcap-block"

    def add(self, records, logs: np.ndarray, starts: np.ndarray, stops: np.ndarray,
            where: str) -> None:
        """The rig channel's messages of one chunk (or a loose one): records[start:stop],
        in file order, with their log times."""
        try:
            _, counts = rigblock.decode_blocks(records, starts, stops, self.numbers,
                                               self.descriptor_set, into=self._rows)
        except rigblock.BlockDecodeError as exc:
            raise InputFileError(self.w.path, f"block message {self.k + exc.index} ({where}): "
                                              f"{exc}") from None
        self.count += int(counts.sum())
        self.k += logs.size
        self.log_times.append(logs)
        self.counts.append(counts)

    def _rows(self, n: int, wide: bool) -> dict[str, np.ndarray]:
        """The next n rows of the output columns, to be filled by decode_blocks; the valve
        column stays uint8 until a block's values need more (then int64: as found)."""
        self._grow(self.count + n)
        if wide and self.out["valve"].dtype == np.uint8:
            self.out["valve"] = self.out["valve"].astype(np.int64)
        return {name: col[self.count:self.count + n] for name, col in self.out.items()}


class _SampleSink(_Sink):
    """The JSON messages of each chunk parsed in one pyarrow call (newline-delimited JSON)."""

    def __init__(self, w: _Walk, cid: int):
        import pyarrow as pa
        import pyarrow.json as pj

        super().__init__(w, cid, _bound(w, _MIN_SAMPLE_RECORD_BYTES), np.int64)
        self.pa, self.pj = pa, pj
        self.fields = [pa.field(name, pa.float64()) for name in SIGNALS] + [
            pa.field("valve", pa.int64())]
        self.parse = pj.ParseOptions(explicit_schema=pa.schema(self.fields),
                                     unexpected_field_behavior="ignore")
        self.layout = "mcap-sample"

    def _check_fields(self, first: bytes, where: str) -> None:
        """The first message must hold rig fields: one that holds none of them is another
        logger's schema on the rig's topic (named, with its fields and the profile keys)."""
        try:
            msg = json.loads(first)
        except ValueError:
            return  # not JSON: said by the parse below
        if not isinstance(msg, dict):
            return
        known = set(SIGNALS) | {"valve"}
        found = sorted(msg)
        unknown = [f for f in found if f not in known]
        if not set(SIGNALS) & set(found) or ("x_m" not in msg and unknown):
            raise InputFileError(self.w.path, f"sample message 0 ({where}) on "
                                              f"{mcap_sample.CHANNEL_TOPIC} holds the fields "
                                              f"{', '.join(found) or 'none'}: no x_m, and "
                                              f"required are {', '.join(SIGNALS[:3])}, p_s_pa, "
                                              "valve (p_r_pa optional). If they are the "
                                              "rig's signals under other names, map them in a "
                                              "rig profile: dialect: mcap; columns: {x_m: {topic:"
                                              f" {mcap_sample.CHANNEL_TOPIC}, field: <name>, unit:"
                                              " m}, p_a_pa: {..., unit: Pa, reference: absolute}"
                                              ", ...} (docs/ingest.md, 'Your own exports')")
        if unknown:
            self.unknown_fields = unknown

    def add(self, records, logs: np.ndarray, starts: np.ndarray, stops: np.ndarray,
            where: str) -> None:
        if not logs.size:
            return
        batch = [records[a:b] for a, b in zip(starts.tolist(), stops.tolist())]
        blob = b"\n".join(batch)
        if blob.count(b"\n") != len(batch) - 1 or b"\r" in blob:
            # JSON has no raw line breaks inside strings: outside them they are whitespace
            blob = b"\n".join(m.replace(b"\n", b" ").replace(b"\r", b" ") for m in batch)
        pa, pj = self.pa, self.pj
        if self.k == 0:
            self._check_fields(batch[0], where)
        try:
            table = pj.read_json(pa.py_buffer(blob), parse_options=self.parse,
                                 read_options=pj.ReadOptions(use_threads=False,
                                                             block_size=len(blob) + 1))
            if table.num_rows != len(batch):
                raise ValueError(f"{table.num_rows} rows for {len(batch)} messages")
        except (pa.ArrowInvalid, ValueError) as exc:
            bad = _first_bad(batch)
            raise InputFileError(self.w.path, f"sample message {bad + self.k} ({where}) is not "
                                              "a valid RigSample JSON object ("
                                              + (_field_problem(batch[bad]) or str(exc))
                                              + ")") from None
        k = len(batch)
        self._grow(self.count + k)
        sl = slice(self.count, self.count + k)
        self.out["t_ns"][sl] = logs.view(np.int64)
        for i, f in enumerate(self.fields):
            col = table.column(i)
            if f.name == "valve" and col.null_count:
                nulls = np.concatenate([c.is_null().to_numpy(zero_copy_only=False)
                                        for c in col.chunks])
                raise InputFileError(self.w.path, f"sample message "
                                                  f"{self.k + int(np.flatnonzero(nulls)[0])} "
                                                  "has no valve value")
            self.out[f.name][sl] = col.to_numpy()  # nulls (dropouts) become NaN
        self.count += k
        self.k += k
        self.log_times.append(logs)
        self.counts.append(np.ones(k, np.int64))


def _first_bad(batch: list[bytes]) -> int:
    for i, data in enumerate(batch):
        try:
            if not isinstance(json.loads(data), dict) or _field_problem(data):
                return i
        except ValueError:
            return i
    return 0


def _field_problem(data: bytes) -> str | None:
    """Which field of a sample message has a value of the wrong type (named, with the value);
    None if every rig field is as the RigSample schema says (or the message is not an
    object: that is said by the caller)."""
    try:
        msg = json.loads(data)
    except ValueError:
        return None
    if not isinstance(msg, dict):
        return None
    for name in SIGNALS:
        v = msg.get(name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            return f"field {name!r} holds {v!r}, not a number"
    v = msg.get("valve")
    if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
        return (f"field 'valve' holds {v!r}: RigSample's valve is an integer, 0 or 1 (a valve "
                "written as a number or boolean can be read through a rig profile: columns."
                "valve: {topic: /rig/sample, field: valve})")
    if v is not None and not np.iinfo(np.int64).min <= v <= np.iinfo(np.int64).max:
        return f"field 'valve' holds {v!r}, beyond a 64-bit integer"
    return None


# --------------------------------------------------------------------------- the read

def read_mcap(stream: BinaryIO, path: str = "<stream>", *, threads: int = DEFAULT_THREADS,
              limits: McapLimits | None = None) -> LogRun:
    """Read an MCAP rig log (block or sample layout) from a binary stream into a `LogRun`.

    Complete chunks are kept even when the file is truncated or a chunk is damaged; every
    skipped part is listed in `LogRun.damage` and sized in `samples_lost_estimate`. Pressures
    of a sample-layout file with ``pressure_reference=gauge`` are converted to absolute with
    meta ``p_atm_pa`` (default 101325 Pa). `threads` decompress chunks ahead; `limits` bound
    the decompressed sizes (McapLimits(): the defaults of params.yaml). `path` is only used in
    messages.

    Raises InputFileError if the stream is not MCAP, holds no rig channel, has a schema that
    does not match, a malformed block/sample message, or an unknown pressure reference.
    """
    limits = limits or McapLimits()
    w = _walk(stream.read(), path, limits)
    cid = _rig_channel(w)
    sink = _layout(w, cid) if cid is not None else None
    for offset, item, records, problem in _opened(w, limits, threads):
        if isinstance(item, Message):
            if sink is not None and item.channel_id == sink.cid:
                sink.add(item.data, np.array([item.log_time], np.uint64), np.zeros(1, np.int64),
                         np.array([len(item.data)]), f"message at byte {offset}")
            continue
        where = f"chunk at byte {offset}"
        msgs = None
        if problem is None:
            try:
                msgs = _index(records, w)
            except (_Malformed, struct.error) as exc:
                problem = f"holds malformed records ({exc})"
        if problem is not None:
            w.damage.append(f"{where} {problem}; skipped")
            if isinstance(problem, _OverLimits):  # a size not trusted: sized by its bytes
                w.lost_bytes += len(item.data)
            else:
                w.lost_uncompressed += item.uncompressed_size
            continue
        if not item.uncompressed_crc:
            w.crc_missing += 1
        if sink is None and (cid := _rig_channel(w)) is not None:
            sink = _layout(w, cid)
        if sink is not None and (mine := msgs[0] == sink.cid).any():
            sink.good_uncompressed += len(records)
            sink.good_compressed += len(item.data)
            sink.add(records, msgs[1][mine], msgs[2][mine], msgs[3][mine], where)
    if sink is None:
        topics = sorted({ch.topic for ch in w.channels.values()})
        if not w.channels and w.damage:
            raise InputFileError(path, "no readable channel records (" + "; ".join(w.damage)
                                 + ")")
        listing = ", ".join(
            f"{ch.topic} ({ch.message_encoding}, "
            f"{w.schemas[ch.schema_id].name if ch.schema_id in w.schemas else 'no schema'})"
            for ch in sorted(w.channels.values(), key=lambda c: c.topic)) or "none"
        raise InputFileError(path, f"no {rigblock.CHANNEL_TOPIC} or {mcap_sample.CHANNEL_TOPIC}"
                                   f" channel (topics found: {listing}). To read other topics, "
                                   "write a rig profile (dialect: ros2 for cdr, mcap for json/"
                                   "protobuf) with columns: {x_m: {topic: ..., field: ..., "
                                   "unit: m}, p_a_pa: {topic: ..., field: ..., unit: Pa, "
                                   "reference: absolute}, ..., valve: {topic: ..., field: ...}} "
                                   "(docs/ingest.md, 'Your own exports')")
    return _logrun(w, sink)


def _logrun(w: _Walk, sink: _Sink) -> LogRun:
    cols = sink.finish()
    n = cols["t_ns"].size
    notes = []
    meta = dict(w.meta or {})
    if w.meta is None:
        notes.append("no 'run' metadata record")
    if w.meta_records > 1:
        notes.append(f"{w.meta_records} 'run' metadata records; the first is used")
    if w.crc_missing:
        notes.append(f"{w.crc_missing} chunk(s) without CRC: bit errors there cannot be detected")
    other = sorted({ch.topic for c, ch in w.channels.items() if c != sink.cid})
    if other:
        notes.append(f"other channels ignored: {', '.join(other)}")
    if getattr(sink, "unknown_fields", None):
        notes.append(f"fields of the first sample message that are not rig fields, ignored: "
                     f"{', '.join(sink.unknown_fields)}")
    signals = {name: cols[name] for name in SIGNALS}
    if sink.layout == "mcap-sample" and w.channels[sink.cid].metadata.get(
            "pressure_reference") == "gauge":
        p_atm = p_atm_from_meta(meta, w.path)
        for name in mcap_sample.PRESSURE_FIELDS:
            signals[name] = signals[name] + p_atm
        notes.append(f"gauge pressures converted with p_atm_pa={p_atm:g}")
        gauge = (tuple(mcap_sample.PRESSURE_FIELDS), p_atm)
    else:
        gauge = ((), None)
    return LogRun(format=sink.layout, meta=meta, t_ns=cols["t_ns"], t_absolute=True,
                  signals=signals, valve=cols["valve"], damage=w.damage,
                  samples_lost_estimate=_lost_samples(w, n, sink),
                  notes=notes, gauge_fields=gauge[0], gauge_p_atm_pa=gauge[1])


def _lost_samples(w: _Walk, n: int, sink: _Sink) -> int:
    """Samples estimated to be in the damaged parts, at the bytes per sample of the chunks
    read: damaged chunks by their declared uncompressed size, other damaged bytes at those
    chunks' compression ratio. What a crashed logger never wrote cannot be counted."""
    if not w.damage:
        return 0
    if not n or not sink.good_uncompressed:
        return 1  # nothing readable to size the damage with: at least one sample lost
    per_sample = sink.good_uncompressed / n
    unsized = w.lost_bytes * sink.good_uncompressed / (sink.good_compressed or 1)
    return int(round((w.lost_uncompressed + unsized) / per_sample))
