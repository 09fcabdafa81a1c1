"""Reading rig logs in MCAP (block and sample layouts) into a `LogRun`, with salvage.

The MCAP framing is parsed here directly rather than through mcap's readers because:

- a truncated or partly written file must give back every complete chunk before the damage
  (mcap 1.6's seeking reader and its time-ordered non-seeking reader recover nothing; its plain
  record stream ends with `EndOfFile` or a bare `struct.error`);
- chunk CRCs must be checked, and a chunk that fails its CRC (or does not decompress) is
  skipped and reported while the chunks around it are kept;
- the block layout's packed fixed-width protobuf fields can be taken as arrays directly and
  chunks decompressed in parallel threads, which is what makes ingest fast.

Records are read in file order (not log-time order), so that backward or repeated time stamps
stay visible to the checks in pipeline.ingest.

Raises `InputFileError` (naming the file and the problem) when nothing usable can be read:
not an MCAP file, no rig channel, an unknown schema, a malformed block message.
"""
from __future__ import annotations

import functools
import json
import mmap
import struct
import threading
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from pipeline.errors import InputFileError
from pipeline.formats import mcap_sample, rigblock
from pipeline.formats.logrun import SIGNALS, LogRun, p_atm_from_meta

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
OP_NAMES = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
            0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
            0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata",
            0x0D: "MetadataIndex", 0x0E: "SummaryOffset", 0x0F: "DataEnd"}
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_REC = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQI")      # start, end, uncompressed size, uncompressed crc
_MSG_HEAD = struct.Struct("<HIQQ")        # channel id, sequence, log time, publish time
_BLOCK_DTYPES = {number: np.dtype(dt) for number, _, dt, _ in rigblock.FIELDS if dt != "varint"}
_BLOCK_NAMES = {number: name for number, name, _, _ in rigblock.FIELDS}
_VALVE_FIELD = 7
DEFAULT_THREADS = 2
# Look-ahead of the worker threads: chunks decompressed ahead of the consumer, each holding
# one chunk buffer. A deeper queue keeps both cores busy when the consumer's thread waits for
# a core on a loaded machine (measured: 8 per thread about 10 % faster than 2 at load 3-4);
# bounded by _AHEAD_BYTES of decompressed chunks, but never below 2 per thread.
_AHEAD_PER_THREAD = 8
_AHEAD_BYTES = 32 * 2**20


class _Malformed(Exception):
    """A record's content does not parse (internal; turned into damage or InputFileError)."""


@dataclass
class _Chunk:
    offset: int
    start_ns: int
    uncompressed_size: int
    crc: int
    compression: str
    data: memoryview


# --------------------------------------------------------------------------- primitives

def _string(buf, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Malformed("string length past the record end")
    n = _U32.unpack_from(buf, pos)[0]
    pos += 4
    if pos + n > end:
        raise _Malformed("string past the record end")
    try:
        return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n
    except UnicodeDecodeError:
        raise _Malformed("string is not UTF-8") from None


def _string_map(buf, pos: int, end: int) -> tuple[dict[str, str], int]:
    if pos + 4 > end:
        raise _Malformed("map length past the record end")
    n = _U32.unpack_from(buf, pos)[0]
    pos += 4
    stop = pos + n
    if stop > end:
        raise _Malformed("map past the record end")
    out = {}
    while pos < stop:
        k, pos = _string(buf, pos, stop)
        v, pos = _string(buf, pos, stop)
        out[k] = v
    return out, pos


def _schema_record(buf, pos, end):
    if pos + 2 > end:
        raise _Malformed("schema record too short")
    sid = struct.unpack_from("<H", buf, pos)[0]
    name, pos = _string(buf, pos + 2, end)
    encoding, pos = _string(buf, pos, end)
    return sid, (name, encoding)


def _channel_record(buf, pos, end):
    if pos + 4 > end:
        raise _Malformed("channel record too short")
    cid, sid = struct.unpack_from("<HH", buf, pos)
    topic, pos = _string(buf, pos + 4, end)
    encoding, pos = _string(buf, pos, end)
    metadata, pos = _string_map(buf, pos, end)
    return cid, (sid, topic, encoding, metadata)


def _read_varint(buf, pos: int, end: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= end:
            raise _Malformed("varint past the end")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise _Malformed("varint longer than 10 bytes")


def _packed_varints(payload: memoryview) -> np.ndarray:
    arr = np.frombuffer(payload, dtype=np.uint8)
    if arr.size == 0 or arr.max() < 0x80:
        return arr.astype(np.int64)
    values, pos, end = [], 0, len(payload)
    while pos < end:
        v, pos = _read_varint(payload, pos, end)
        if v >= 1 << 63:
            v -= 1 << 64
        values.append(v)
    return np.asarray(values, dtype=np.int64)


def decode_block(data) -> dict[str, np.ndarray]:
    """Decode one serialized aircap.RigBlock into arrays keyed by rigblock.FIELD_NAMES.

    Fast path for the packed encoding the format prescribes: each fixed-width field's bytes are
    taken as an array (a view of `data`, no per-sample work). Unpacked encodings (legal
    protobuf) fall back to the protobuf library. Returns t_ns int64, float64 signals, valve
    int64. Raises ValueError if the message does not parse or its fields differ in length.
    """
    view = memoryview(data)
    end = len(view)
    parts: dict[int, list] = {}
    pos = 0
    try:
        while pos < end:
            tag, pos = _read_varint(view, pos, end)
            number, wire = tag >> 3, tag & 7
            if wire == 2:
                n, pos = _read_varint(view, pos, end)
                if pos + n > end:
                    raise _Malformed(f"field {number} runs past the message end")
                payload = view[pos:pos + n]
                pos += n
                if number in _BLOCK_DTYPES:
                    if n % 8:
                        raise _Malformed(f"field {_BLOCK_NAMES[number]} has {n} bytes, "
                                         "not a multiple of 8")
                    parts.setdefault(number, []).append(
                        np.frombuffer(payload, dtype=_BLOCK_DTYPES[number]))
                elif number == _VALVE_FIELD:
                    parts.setdefault(number, []).append(_packed_varints(payload))
            elif number in _BLOCK_NAMES:
                return _decode_block_protobuf(bytes(view))
            elif wire == 0:
                _, pos = _read_varint(view, pos, end)
            elif wire == 1:
                pos += 8
            elif wire == 5:
                pos += 4
            else:
                raise _Malformed(f"wire type {wire} of field {number}")
        if pos != end:
            raise _Malformed("message ends inside a field")
    except _Malformed as exc:
        raise ValueError(f"RigBlock does not parse: {exc}") from None
    out = {}
    for number, name in _BLOCK_NAMES.items():
        chunks = parts.get(number, [])
        if len(chunks) == 1:
            out[name] = chunks[0]
        elif chunks:
            out[name] = np.concatenate(chunks)
        else:
            out[name] = np.empty(0, dtype=np.int64 if number in (1, 7) else np.float64)
    _check_block_lengths(out)
    return out


def _decode_block_protobuf(data: bytes) -> dict[str, np.ndarray]:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fdp in descriptor_pb2.FileDescriptorSet.FromString(rigblock.file_descriptor_set()).file:
        pool.Add(fdp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(rigblock.SCHEMA_NAME))
    try:
        msg = cls.FromString(data)
    except Exception as exc:  # protobuf's DecodeError has no stable import path
        raise ValueError(f"RigBlock does not parse: {exc}") from None
    out = {}
    for number, name, dtype, _ in rigblock.FIELDS:
        values = getattr(msg, name)
        out[name] = np.asarray(values, dtype=np.int64 if dtype in ("<i8", "varint") else np.float64)
    _check_block_lengths(out)
    return out


def _check_block_lengths(out: dict[str, np.ndarray]) -> None:
    n = out["t_ns"].size
    bad = [f"{k}={v.size}" for k, v in out.items() if v.size != n]
    if bad:
        raise ValueError(f"RigBlock fields differ in length: t_ns={n}, {', '.join(bad)}")


# --------------------------------------------------------------------------- the file walk

class _Walk:
    """State of one pass over an MCAP file's records, in file order."""

    def __init__(self, path: str):
        self.path = path
        self.meta: dict[str, str] | None = None
        self.meta_records = 0
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, tuple[int, str, str, dict[str, str]]] = {}
        self.chunks: list[_Chunk] = []
        self.loose_messages: list[tuple[int, int, memoryview]] = []  # (channel, log_time, data)
        self.damage: list[str] = []
        self.lost_bytes = 0          # file bytes of damaged parts with no declared size
        self.lost_uncompressed = 0   # declared uncompressed size of damaged chunks
        self.complete = False        # footer and closing magic found
        self.crc_missing = 0


def _resync(buf, pos: int, end: int) -> int | None:
    """Find the next offset >= pos that starts a plausible Chunk record, or None."""
    while True:
        pos = buf.find(b"\x06", pos, end)
        if pos < 0 or pos + 9 + 40 > end:
            return None
        length = _U64.unpack_from(buf, pos + 1)[0]
        body = pos + 9
        if body + length <= end and length >= 40:
            try:
                comp, p = _string(buf, body + _CHUNK_HEAD.size, body + length)
                if comp in ("", "zstd", "lz4"):
                    n = _U64.unpack_from(buf, p)[0]
                    if p + 8 + n == body + length:
                        return pos
            except _Malformed:
                pass
        pos += 1


def _walk(buf, path: str) -> _Walk:
    w = _Walk(path)
    end = len(buf)
    if end < len(MAGIC) or bytes(buf[:len(MAGIC)]) != MAGIC:
        raise InputFileError(path, "not an MCAP file (the first 8 bytes are not the MCAP magic)")
    pos = len(MAGIC)
    in_summary = False
    while pos < end:
        if pos + 9 > end:
            w.damage.append(f"truncated at byte {end}: {end - pos} byte(s) of a record header")
            w.lost_bytes += end - pos
            break
        op, length = _REC.unpack_from(buf, pos)
        body, stop = pos + 9, pos + 9 + length
        if op not in OP_NAMES or stop > end:
            nxt = _resync(buf, pos + 1, end)
            if op == OP_CHUNK and body + _CHUNK_HEAD.size <= end:
                w.lost_uncompressed += _CHUNK_HEAD.unpack_from(buf, body)[2]
            elif op not in OP_NAMES or op == OP_CHUNK:
                # unknown bytes may have held chunks; a cut index or summary record held none
                w.lost_bytes += (end if nxt is None else nxt) - pos
            what = OP_NAMES.get(op, f"unknown opcode 0x{op:02x}")
            if nxt is None:
                if stop > end and op in OP_NAMES:
                    w.damage.append(f"truncated at byte {end} inside a {what} record that "
                                    f"starts at byte {pos} and needs {length} bytes")
                else:
                    w.damage.append(f"unreadable data from byte {pos} to the end ({what})")
                break
            w.damage.append(f"unreadable data at bytes {pos}..{nxt} ({what}); resumed at the "
                            "next chunk")
            pos = nxt
            continue
        try:
            if op == OP_CHUNK:
                start_ns, _, usize, crc = _CHUNK_HEAD.unpack_from(buf, body)
                comp, p = _string(buf, body + _CHUNK_HEAD.size, stop)
                n = _U64.unpack_from(buf, p)[0]
                if p + 8 + n != stop:
                    raise _Malformed("records length does not match the chunk length")
                if not in_summary:
                    w.chunks.append(_Chunk(pos, start_ns, usize, crc, comp,
                                           memoryview(buf)[p + 8:stop]))
            elif op == OP_METADATA and not in_summary:
                name, p = _string(buf, body, stop)
                if name == "run":
                    data, _ = _string_map(buf, p, stop)
                    w.meta_records += 1
                    if w.meta is None:
                        w.meta = data
            elif op == OP_SCHEMA:
                sid, val = _schema_record(buf, body, stop)
                w.schemas.setdefault(sid, val)
            elif op == OP_CHANNEL:
                cid, val = _channel_record(buf, body, stop)
                w.channels.setdefault(cid, val)
            elif op == OP_MESSAGE and not in_summary:
                cid, _, log_time, _ = _MSG_HEAD.unpack_from(buf, body)
                w.loose_messages.append((cid, log_time, memoryview(buf)[body + 22:stop]))
            elif op == OP_DATA_END:
                in_summary = True
            elif op == OP_FOOTER:
                if bytes(buf[stop:stop + len(MAGIC)]) == MAGIC:
                    w.complete = True
                else:
                    w.damage.append(f"footer at byte {pos} is not followed by the closing magic")
                break
        except (_Malformed, struct.error) as exc:
            w.damage.append(f"malformed {OP_NAMES[op]} record at byte {pos}: {exc}")
            w.lost_bytes += stop - pos
        pos = stop
    if not w.complete and not w.damage:
        w.damage.append(f"file ends at byte {end} without a footer (truncated or still being "
                        "written)")
    return w


# --------------------------------------------------------------------------- chunks

_local = threading.local()

try:  # zlib-ng's CRC32 (SIMD): 3.7x zlib's here, the same values; zlib if it is missing
    from zlib_ng.zlib_ng import crc32 as _crc32
except ImportError:  # pragma: no cover - zlib-ng is a dependency
    _crc32 = zlib.crc32


class _LibZstd:
    """libzstd's one-shot ZSTD_decompressDCtx through ctypes, into a buffer we own.

    python-zstandard offers one-shot decompression only into a new bytes object (an
    allocation and page faults per chunk) and a streaming reader into a buffer; the one-shot
    call of the system's libzstd (Debian: libzstd1, which apt itself needs) into a reused
    buffer is about 8 % faster here. `load()` is None when the library is missing or older
    than 1.4; the reader then uses python-zstandard. ctypes releases the GIL for the call.
    """

    _lib = None
    _tried = False
    _lock = threading.Lock()

    @classmethod
    def load(cls):
        if cls._tried:
            return cls._lib
        with cls._lock:  # the first chunks of a read ask from several threads at once
            if not cls._tried:
                cls._lib = cls._load()
                cls._tried = True
        return cls._lib

    @staticmethod
    def _load():
        import ctypes
        import ctypes.util
        try:
            lib = ctypes.CDLL(ctypes.util.find_library("zstd") or "libzstd.so.1")
            lib.ZSTD_versionNumber.restype = ctypes.c_uint
            if lib.ZSTD_versionNumber() < 10400:
                return None
            lib.ZSTD_createDCtx.restype = ctypes.c_void_p
            lib.ZSTD_freeDCtx.argtypes = [ctypes.c_void_p]
            lib.ZSTD_decompressDCtx.restype = ctypes.c_size_t
            lib.ZSTD_decompressDCtx.argtypes = [ctypes.c_void_p, ctypes.c_void_p,
                                                ctypes.c_size_t, ctypes.c_void_p,
                                                ctypes.c_size_t]
            lib.ZSTD_isError.restype = ctypes.c_uint
            lib.ZSTD_isError.argtypes = [ctypes.c_size_t]
            lib.ZSTD_getErrorName.restype = ctypes.c_char_p
            lib.ZSTD_getErrorName.argtypes = [ctypes.c_size_t]
        except (OSError, AttributeError):
            return None
        return lib

    def __init__(self, lib):
        self.lib = lib
        self.dctx = lib.ZSTD_createDCtx()
        if not self.dctx:
            raise MemoryError("ZSTD_createDCtx failed")

    def __del__(self):
        if getattr(self, "dctx", None):
            self.lib.ZSTD_freeDCtx(self.dctx)
            self.dctx = None

    def into(self, src, dst: np.ndarray) -> int:
        """Decompress all of `src` (one frame: the chunk's records) into `dst`; the number of
        bytes written. Raises ValueError with libzstd's reason if it fails (damaged data, or
        more data than `dst` holds)."""
        src_arr = np.frombuffer(src, dtype=np.uint8)
        n = self.lib.ZSTD_decompressDCtx(self.dctx, dst.ctypes.data, dst.size,
                                         src_arr.ctypes.data, src_arr.size)
        if self.lib.ZSTD_isError(n):
            raise ValueError(self.lib.ZSTD_getErrorName(n).decode("ascii", "replace"))
        return int(n)


class _BufferPool:
    """Reusable buffers for decompressed chunks, shared by the worker threads.

    Decompressing every chunk into a fresh `bytes` object costs an allocation and first-touch
    page faults for every byte of the file (168 MiB for an hour at 1 kHz); a few reused
    buffers of a chunk's size stay mapped and mostly in cache, so the CRC and the copies into
    the columns that follow read hot memory. A buffer is taken by the worker that decompresses
    a chunk and given back by the consumer once the chunk's samples are copied out; `get`
    never blocks (an empty pool allocates), so there is no deadlock, and the number of buffers
    is bounded by the chunks in flight.
    """

    def __init__(self):
        self._free: list[np.ndarray] = []
        self._lock = threading.Lock()
        self._hot = threading.local()  # the buffer this thread gave back last (`hot`)

    def get(self, size: int) -> np.ndarray:
        b = getattr(self._hot, "buf", None)
        if b is not None and b.size >= size:
            self._hot.buf = None
            return b
        with self._lock:
            for i, b in enumerate(self._free):
                if b.size >= size:
                    return self._free.pop(i)
        return np.empty(size, dtype=np.uint8)

    def put(self, buf, hot: bool = False) -> None:
        """Give a buffer back; `hot`: by the worker thread that just wrote and read it, which
        takes it again next (still in its core's cache) instead of another one."""
        if isinstance(buf, np.ndarray):
            if hot and getattr(self._hot, "buf", None) is None:
                self._hot.buf = buf
                return
            with self._lock:
                self._free.append(buf)


def _zstd_into(chunk: _Chunk, dctx, pool: _BufferPool):
    """Decompress a zstd chunk into a pooled buffer; return (records, buffer, problem).

    The frame header's content size must equal the chunk's declared uncompressed size (the
    buffer is sized from it); frames without a content size go through `decompress`.
    """
    import zstandard

    declared = zstandard.frame_content_size(chunk.data)  # ZstdError: not a zstd frame
    usize = chunk.uncompressed_size
    if declared < 0:  # content size not in the frame header
        out = dctx.decompress(chunk.data, max_output_size=usize)
        return out, None, None
    if declared != usize:
        return None, None, f"decompresses to {declared} bytes; the chunk header says {usize}"
    buf = pool.get(usize + 1)  # one spare byte: a frame that holds more is seen, not cut
    try:
        lib = _LibZstd.load()
        if lib is not None:
            one_shot = getattr(_local, "libzstd", None)
            if one_shot is None:
                one_shot = _local.libzstd = _LibZstd(lib)  # freed with its thread
            n = one_shot.into(chunk.data, buf[:usize + 1])
        else:
            n = dctx.stream_reader(chunk.data).readinto(memoryview(buf)[:usize + 1])
    except BaseException:
        pool.put(buf)
        raise
    if n != usize:
        pool.put(buf)
        return None, None, f"decompresses to {n} bytes; the chunk header says {usize}"
    return memoryview(buf)[:usize], buf, None


def _decompress(chunk: _Chunk, pool: _BufferPool | None = None):
    """Decompress and CRC-check one chunk.

    Returns (records, buffer, None) or (None, None, problem); `buffer` is the pooled buffer
    that `records` views (give it back with pool.put when done), or None.
    """
    buf = None
    try:
        if chunk.compression == "zstd":
            import zstandard
            dctx = getattr(_local, "zstd", None)
            if dctx is None:
                dctx = _local.zstd = zstandard.ZstdDecompressor()
            if pool is None:
                out = dctx.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
            else:
                out, buf, problem = _zstd_into(chunk, dctx, pool)
                if problem is not None:
                    return None, None, problem
        elif chunk.compression == "lz4":
            import lz4.frame
            out = lz4.frame.decompress(bytes(chunk.data))
        elif chunk.compression == "":
            out = chunk.data
        else:
            return None, None, f"unknown chunk compression {chunk.compression!r}"
    except Exception as exc:  # zstandard.ZstdError / lz4 RuntimeError: a damaged chunk
        return None, None, f"does not decompress ({type(exc).__name__}: {exc})"
    if len(out) != chunk.uncompressed_size:
        return None, None, (f"decompresses to {len(out)} bytes; the chunk header says "
                            f"{chunk.uncompressed_size}")
    if chunk.crc and _crc32(out) != chunk.crc:  # releases the GIL for the CRC
        if pool is not None:
            pool.put(buf)
        return None, None, "fails its CRC check"
    return out, buf, None


def _index_chunk(records, chunk_pos: int):
    """Messages, schemas and channels of one decompressed chunk (no shared state: runs in a
    worker thread). Returns (messages as (channel id, log_time, start, stop), schemas, channels).
    """
    end = len(records)
    pos = 0
    msgs, schemas, channels = [], {}, {}
    unpack_rec, unpack_msg = _REC.unpack_from, _MSG_HEAD.unpack_from
    append = msgs.append
    while pos < end:
        op, length = unpack_rec(records, pos)
        body, stop = pos + 9, pos + 9 + length
        if stop > end:
            raise _Malformed(f"record at offset {pos} of the chunk at byte {chunk_pos} runs past "
                             "the chunk end")
        if op == OP_MESSAGE:
            cid, _, log_time, _ = unpack_msg(records, body)
            append((cid, log_time, body + 22, stop))
        elif op == OP_SCHEMA:
            sid, val = _schema_record(records, body, stop)
            schemas.setdefault(sid, val)
        elif op == OP_CHANNEL:
            cid, val = _channel_record(records, body, stop)
            channels.setdefault(cid, val)
        pos = stop
    return msgs, schemas, channels


def _process_chunk(chunk: _Chunk, pool: _BufferPool | None = None):
    """Worker: decompress, CRC-check and index one chunk.

    Returns (records, index, problem, buffer): `buffer` is the pooled buffer `records` views
    (or None), to be given back once the records are used.
    """
    records, buf, problem = _decompress(chunk, pool)
    if problem is not None:
        return None, None, problem, None
    try:
        return records, _index_chunk(records, chunk.offset), None, buf
    except (_Malformed, struct.error) as exc:
        if pool is not None:
            pool.put(buf)
        return None, None, f"holds malformed records ({exc})", None


class _Chain:
    """Where each chunk's samples go in the output columns: chunk i starts where chunk i-1
    ends (file order). Each chunk's sample count is set once, by whoever places the chunk (its
    worker thread on the fast path, else the reader; 0 for a damaged chunk); a start is known
    once every count before it is."""

    def __init__(self, n_chunks: int):
        self.counts: list[int | None] = [None] * n_chunks
        self.starts: list[int | None] = [0] + [None] * n_chunks
        self.known = 0  # starts[0..known] are known
        self.aborted = False
        self._cv = threading.Condition()

    def set_count(self, i: int, n: int) -> None:
        with self._cv:
            if self.counts[i] is not None:
                raise RuntimeError(f"chunk {i} placed twice")  # a bug, never bad input
            self.counts[i] = n
            while self.known < len(self.counts) and self.counts[self.known] is not None:
                self.starts[self.known + 1] = self.starts[self.known] + self.counts[self.known]
                self.known += 1
            self._cv.notify_all()

    def start(self, i: int) -> int | None:
        """The first output row of chunk i, once known (None if the read was abandoned)."""
        with self._cv:
            while self.known < i and not self.aborted:
                self._cv.wait()
            return self.starts[i] if self.known >= i else None

    def abort(self) -> None:
        with self._cv:
            self.aborted = True
            self._cv.notify_all()


class _FastPath:
    """What the worker threads need to place a chunk themselves: the chain, and the block
    sink once the reader has made it and placed every chunk held back before it (None until
    then, and for the sample layout)."""

    def __init__(self, n_chunks: int):
        self.chain = _Chain(n_chunks)
        self.sink: "_BlockSink | None" = None


class _Handoff:
    """One chunk between the worker thread that reads it and the consumer.

    The worker decompresses, checks and indexes the chunk and publishes the result (`take`),
    then waits for the consumer's verdict (`give`): the copies of the chunk's samples into the
    output columns, which it runs at once, while the decompressed records are still in its
    core's cache, before giving the buffer back; or None (nothing to copy, or the consumer
    copies later itself and keeps the buffer). Every handoff must be given exactly once, or its
    worker waits for ever: `_stream_chunks` gives None to all the consumer left (an error).
    """

    def __init__(self, chunk: _Chunk, buffers: _BufferPool | None, index: int = 0,
                 fast: "_FastPath | None" = None):
        self.chunk, self.buffers, self.index, self.fast = chunk, buffers, index, fast
        self._ready, self._plan, self._done = (threading.Event(), threading.Event(),
                                               threading.Event())
        self.result = self.error = self.copy_error = None
        self.ops = self.held = None
        self.given = False
        self.placed = None  # (samples, messages) when the worker places the chunk itself

    def run(self) -> None:
        """In a worker thread."""
        try:
            self.result = _process_chunk(self.chunk, self.buffers)
            local = self._local_plan()
        except BaseException as exc:  # handed to the consumer by take()
            self.error = exc
            self._ready.set()
            self._done.set()
            return
        if local is not None:  # the chunk is ours: its count is set, the reader skips it
            self.fast.chain.set_count(self.index, local[1])
            self.placed = (local[1], local[2])
        self._ready.set()
        if local is not None:
            self._place(local)
            return
        self._plan.wait()
        try:
            if self.ops is not None:
                _run_copies(self.ops, self.buffers, self.held, hot=True)
        except BaseException as exc:  # raised in the consumer by wait_done()
            self.copy_error = exc
        finally:
            self.ops = self.held = None
            self._done.set()

    def _local_plan(self):
        """(runs, samples, messages) if this worker places the chunk itself: the block sink is
        ready for it, and every rig message of the chunk takes the fast path."""
        sink = self.fast.sink if self.fast is not None else None
        records, index, problem, _ = self.result
        if sink is None or problem is not None:
            return None
        local = _local_plan(records, [(m[2], m[3]) for m in index[0] if m[0] == sink.cid])
        return local if local is not None and local[1] > 0 else None

    def _place(self, local) -> None:
        """Copy the chunk's runs to its rows once the chain says where they start."""
        records, _, _, buf = self.result
        try:
            start = self.fast.chain.start(self.index)
            if start is None:  # the read was abandoned
                return
            out, pos, ops = self.fast.sink.out, start, []
            if start + local[1] > out[1].size:  # cannot happen: the sink checked the bound
                raise RuntimeError(f"chunk {self.index} does not fit the output columns")
            for run in local[0]:
                ops.extend(_run_copies_at(out, pos, records, run))
                pos += run[1] * run[2]
            _run_copies(ops, self.buffers, buf, hot=True)
        except BaseException as exc:  # raised in the consumer by wait_done()
            self.copy_error = exc
        finally:
            self._done.set()

    def take(self):
        """(records, index, problem, buffer) of the chunk, as _process_chunk returns them."""
        self._ready.wait()
        if self.error is not None:
            raise self.error
        return self.result

    def give(self, ops: list | None, held=None) -> None:
        """Let the worker run `ops` and give `held` back (None: it has nothing to do)."""
        if not self.given:
            self.given = True
            self.ops, self.held = ops, held
            self._plan.set()

    def is_done(self) -> bool:
        return self._done.is_set()

    def wait_done(self) -> None:
        self._done.wait()
        if self.copy_error is not None:
            raise self.copy_error


# --------------------------------------------------------------------------- layouts

RIG_TOPICS = (rigblock.CHANNEL_TOPIC, mcap_sample.CHANNEL_TOPIC)


def _make_sink(w: _Walk, buffers: _BufferPool):
    layout, cid = _layout(w)
    if layout == "mcap-block":
        return _BlockSink(w, cid, buffers)
    return _SampleSink(w, cid, buffers)


def _layout(w: _Walk) -> tuple[str, int]:
    """Pick the rig channel; return (layout, channel id). Raises InputFileError."""
    found = {cid: ch for cid, ch in w.channels.items()
             if ch[1] in (rigblock.CHANNEL_TOPIC, mcap_sample.CHANNEL_TOPIC)}
    if not found:
        topics = sorted({ch[1] for ch in w.channels.values()})
        if not w.channels and w.damage:
            raise InputFileError(w.path, "no readable channel records (" + "; ".join(w.damage)
                                 + ")")
        raise InputFileError(w.path, f"no {rigblock.CHANNEL_TOPIC} or {mcap_sample.CHANNEL_TOPIC}"
                                     f" channel (topics found: {topics or 'none'})")
    if len(found) > 1:
        raise InputFileError(w.path, "more than one rig channel: "
                                     + ", ".join(ch[1] for ch in found.values()))
    cid, (sid, topic, encoding, _) = next(iter(found.items()))
    schema = w.schemas.get(sid)
    if topic == rigblock.CHANNEL_TOPIC:
        if encoding != "protobuf" or schema is None or schema[0] != rigblock.SCHEMA_NAME:
            raise InputFileError(w.path, f"channel {topic} has message encoding {encoding!r} and "
                                         f"schema {schema and schema[0]!r}; expected protobuf "
                                         f"{rigblock.SCHEMA_NAME}")
        return "mcap-block", cid
    if encoding != "json" or schema is None or schema[0] != mcap_sample.SCHEMA_NAME:
        raise InputFileError(w.path, f"channel {topic} has message encoding {encoding!r} and "
                                     f"schema {schema and schema[0]!r}; expected json "
                                     f"{mcap_sample.SCHEMA_NAME}")
    return "mcap-sample", cid


def _look_ahead(w: _Walk, threads: int) -> int:
    """Chunks in flight: _AHEAD_PER_THREAD per thread, fewer for big chunks (_AHEAD_BYTES)."""
    biggest = max((c.uncompressed_size for c in w.chunks), default=1) or 1
    return max(2 * threads, min(_AHEAD_PER_THREAD * threads, _AHEAD_BYTES // biggest))


def _stream_chunks(w: _Walk, pool: ThreadPoolExecutor | None, threads: int,
                   buffers: _BufferPool | None = None, fast: _FastPath | None = None):
    """Yield (chunk, records, messages, buffer, handoff) for the good chunks in file order.

    The `pool`'s worker threads decompress, CRC-check and index up to
    _look_ahead(w, threads) chunks ahead of the consumer (bounded memory); without a pool
    this is done here and `handoff` is None. Damaged chunks go to w.damage. Schemas and
    channels found in a chunk are registered in w before the chunk is yielded. With
    `buffers`, zstd chunks are decompressed into its reused buffers: the consumer gives
    `buffer` back (buffers.put) when it no longer needs `records`, or hands it with the
    chunk's copies to the worker (`handoff.give`), which must be given exactly once.
    """
    ahead = _look_ahead(w, threads)
    queued: list[_Handoff] = []
    made: list[_Handoff] = []
    try:
        for i, chunk in enumerate(w.chunks):
            handoff = None
            if pool is None:
                result = _process_chunk(chunk, buffers)
            else:
                while len(queued) < ahead and i + len(queued) < len(w.chunks):
                    h = _Handoff(w.chunks[i + len(queued)], buffers, i + len(queued), fast)
                    made.append(h)
                    pool.submit(h.run)
                    queued.append(h)
                handoff = queued.pop(0)
                result = handoff.take()
            records, index, problem, buf = result
            if problem is not None:
                if handoff is not None:
                    handoff.give(None)
                if fast is not None:
                    fast.chain.set_count(i, 0)
                w.damage.append(f"chunk at byte {chunk.offset} {problem}; skipped")
                w.lost_uncompressed += chunk.uncompressed_size
                continue
            msgs, schemas, channels = index
            for sid, val in schemas.items():
                w.schemas.setdefault(sid, val)
            for cid, val in channels.items():
                w.channels.setdefault(cid, val)
            if not chunk.crc:
                w.crc_missing += 1
            yield chunk, records, msgs, buf, handoff
            made = [h for h in made if not h.given and h.placed is None]
    finally:
        if fast is not None:
            fast.chain.abort()  # harmless after a complete read: every start is known
        for h in made:  # abandoned (an error downstream): let every worker go
            h.give(None)


def _packed_fields(buf, start: int, stop: int):
    """[(field number, offset, nbytes)] of a message made only of length-delimited fields with
    one-byte tags (what encode_block writes), or None if anything else appears."""
    out = []
    pos = start
    while pos < stop:
        tag = buf[pos]
        if tag & 0x80 or tag & 7 != 2 or pos + 1 >= stop:
            return None
        b = buf[pos + 1]
        pos += 2
        n = b & 0x7F
        shift = 7
        while b & 0x80:
            if pos >= stop:
                return None
            b = buf[pos]
            pos += 1
            n |= (b & 0x7F) << shift
            shift += 7
        out.append((tag >> 3, pos, n))
        pos += n
    return out if pos == stop else None


_OUT_DTYPES = {1: np.dtype("<i8"), 2: np.dtype("<f8"), 3: np.dtype("<f8"), 4: np.dtype("<f8"),
               5: np.dtype("<f8"), 6: np.dtype("<f8"), 7: np.dtype(np.uint8)}
_FIELD_ORDER = [1, 2, 3, 4, 5, 6, 7]
_MIN_BLOCK_BYTES_PER_SAMPLE = 6 * 8 + 1


def _canonical_fields(buf, start: int, stop: int):
    """(fields, n) if the message is in the canonical packed encoding (what encode_block
    writes: fields 1..7 in order, one-byte tags, six fixed-width fields of n values and n
    valve bytes), else None. The valve bytes are not checked here (< 0x80: one-byte varints)."""
    fields = _packed_fields(buf, start, stop)
    if fields is None or len(fields) != 7 or fields[0][2] % 8:
        return None
    if [f[0] for f in fields] != _FIELD_ORDER:
        return None
    n = fields[0][2] // 8
    if n == 0 or fields[6][2] != n or any(f[2] != 8 * n for f in fields[1:6]):
        return None
    return fields, n


def _header_offsets(fields, start: int, stop: int) -> np.ndarray:
    """Offsets (from the message start) of every byte that is not field payload: the tags and
    length varints. Two messages of the same length whose bytes agree there parse alike."""
    return _header_offsets_of(tuple((off - start, nbytes) for _, off, nbytes in fields),
                              stop - start)


@functools.lru_cache(maxsize=64)
def _header_offsets_of(fields: tuple, length: int) -> np.ndarray:
    """_header_offsets for fields as (offset from the message start, bytes); the same few
    layouts recur in every chunk of a file. The array is shared: read it, never write it."""
    parts, prev = [], 0
    for off, nbytes in fields:
        parts.append(np.arange(prev, off))
        prev = off + nbytes
    parts.append(np.arange(prev, length))
    out = np.concatenate(parts)
    out.flags.writeable = False
    return out


def _run_at(records, mine: list, i: int):
    """The run of messages starting at mine[i] (a chunk's (start, stop) message spans) that
    the fast path copies: consecutive messages in the canonical encoding, equally long and
    equally spaced, whose tag and length bytes agree with the first one's and whose valve bytes
    are one-byte varints. Returns (fields, n, k, stride, valve view) for k messages of n
    samples, or (None, k) for k messages that need the general decoder."""
    start, stop = mine[i]
    canon = _canonical_fields(records, start, stop)
    if canon is None:
        return None, 1
    fields, n = canon
    count = len(mine)
    length, j, stride = stop - start, i + 1, stop - start
    if j < count and mine[j][1] - mine[j][0] == length and mine[j][0] >= stop:
        stride = mine[j][0] - start
        while (j < count and mine[j][1] - mine[j][0] == length
               and mine[j][0] - mine[j - 1][0] == stride):
            j += 1
    k = j - i
    if k > 1:
        heads = np.ndarray((k, length), dtype=np.uint8, buffer=records, offset=start,
                           strides=(stride, 1))
        idx = _header_offsets(fields, start, stop)
        differs = (heads[1:, idx] != heads[0, idx]).any(axis=1)
        if differs.any():  # the run ends before the first message laid out otherwise
            k = 1 + int(np.argmax(differs))
    valve = np.ndarray((k, n), dtype=np.uint8, buffer=records, offset=fields[6][1],
                       strides=(stride, 1))
    if valve.max() >= 0x80:  # multi-byte varints somewhere: the general path
        return None, k
    return fields, n, k, stride, valve


def _run_copies_at(out: dict, pos: int, records, run) -> list:
    """(destination, source) views copying `run` (from _run_at) to rows pos.. of `out`."""
    fields, n, k, stride, valve = run
    sl = slice(pos, pos + k * n)
    ops = []
    for number, off, _ in fields[:6]:
        src = np.ndarray((k, n), dtype=_OUT_DTYPES[number], buffer=records, offset=off,
                         strides=(stride, 8))
        ops.append((out[number][sl].reshape(k, n), src))
    ops.append((out[7][sl].reshape(k, n), valve))
    return ops


def _local_plan(records, mine: list):
    """The runs of a chunk whose messages all take the fast path, with their sample and
    message totals: (runs, n, k); None if any message needs the general decoder."""
    runs, n_total, k_total, i = [], 0, 0, 0
    while i < len(mine):
        run = _run_at(records, mine, i)
        if run[0] is None:
            return None
        runs.append(run)
        n_total += run[1] * run[2]
        k_total += run[2]
        i += run[2]
    return runs, n_total, k_total


class _BlockSink:
    """Copies each block message's packed fields once, straight into the output columns.

    The outputs are allocated for an upper bound of the sample count (every sample takes at
    least 49 bytes of a chunk in any encoding); pages never written are never touched, so this
    costs no memory. Positions are assigned in file order.

    Fast path: a run of consecutive messages of a chunk in the canonical encoding, equally
    long and equally spaced (what every writer of fixed-size blocks produces), whose tag and
    length bytes all agree with the first one's, is copied with one strided numpy copy per
    field for the whole run. With worker threads, a chunk's copies run in the worker that
    decompressed it (its `_Handoff`), which gives the chunk's buffer back to `buffers` when
    they are done; a chunk made only of such runs the worker places itself (`take_placed`).
    Anything else (multi-byte valve varints, unpacked fields, other order, a malformed
    message) goes through `decode_block`, in the caller's thread.
    """

    def __init__(self, w: _Walk, cid: int, buffers: _BufferPool | None = None):
        self.w, self.cid = w, cid
        self.buffers = buffers
        self.pending: list[_Handoff] = []  # chunks whose copies run in their worker thread
        self.ops: list = []      # copies planned for the chunk being parsed
        bound = sum(c.uncompressed_size for c in w.chunks) + sum(len(m[2]) for m in
                                                                 w.loose_messages)
        self.capacity = bound // _MIN_BLOCK_BYTES_PER_SAMPLE + 1
        self.out = {number: np.empty(self.capacity, dtype=_OUT_DTYPES[number])
                    for number in _FIELD_ORDER}
        # Worker threads may place chunks themselves only while the columns cannot need to
        # grow: every sample takes at least 49 bytes in any encoding.
        self.fast_ok = self.capacity >= bound // 49 + 1
        self.pos = 0
        self.k = 0
        self.good_uncompressed = 0

    def add(self, records, msgs, usize: int, where: str, held=None,
            handoff: "_Handoff | None" = None) -> None:
        """Take the rig channel's messages of one chunk (`records` its bytes, `msgs` its
        message index) or of loose messages (records None); `held` is the pooled buffer behind
        `records`, given back to the pool once everything is copied out of it. With the
        chunk's `handoff`, the copies run in the worker thread that read the chunk."""
        self.good_uncompressed += usize
        cid = self.cid
        if records is None:  # loose messages: each holds its own bytes
            for msg in msgs:
                if msg[0] == cid:
                    self._one(msg[2], 0, len(msg[2]), where)
            return
        self.ops = ops = []
        try:
            self._plan(records, [(m[2], m[3]) for m in msgs if m[0] == cid], where, ops)
        except BaseException:
            self.drain()
            raise
        if handoff is None or not ops:  # here (one thread, chunks held back, loose messages)
            _run_copies(ops, self.buffers, held)
            if handoff is not None:
                handoff.give(None)
            return
        self.ops = []  # the copies are the worker's now (drain must not run them again)
        handoff.give(ops, held)
        self._pend(handoff)

    def take_placed(self, handoff: "_Handoff", usize: int) -> None:
        """Count a chunk that its worker thread places and copies itself (_Handoff.placed);
        drain() waits for those copies like for the others."""
        self.good_uncompressed += usize
        self.k += handoff.placed[1]
        handoff.given = True  # it waits for nothing from us
        self._pend(handoff)

    def _pend(self, handoff: "_Handoff") -> None:
        self.pending = [p for p in self.pending if not p.is_done()]
        self.pending.append(handoff)

    def _plan(self, records, mine: list, where: str, ops: list) -> None:
        """Assign positions to the messages of a chunk; append the fast-path copies to `ops`
        as (destination view, source view); store general-path messages at once."""
        i, count = 0, len(mine)
        while i < count:
            run = _run_at(records, mine, i)
            if run[0] is None:  # general path for these messages
                for start_, stop_ in mine[i:i + run[1]]:
                    self._one(records, start_, stop_, where)
                i += run[1]
                continue
            fields, n, k, stride, valve = run
            self._grow(self.pos + k * n)
            ops.extend(_run_copies_at(self.out, self.pos, records, run))
            self.pos += k * n
            self.k += k
            i += k

    def _one(self, buf, start: int, stop: int, where: str) -> None:
        """One message through the general decoder (any legal protobuf encoding)."""
        try:
            block = decode_block(memoryview(buf)[start:stop])
        except ValueError as exc:
            raise InputFileError(self.w.path, f"block message {self.k} ({where}): "
                                              f"{exc}") from None
        n = block["t_ns"].size
        self._grow(self.pos + n)
        for number, name in _BLOCK_NAMES.items():
            if number == _VALVE_FIELD:
                self._put_valve(self.pos, block[name])
            else:
                self.out[number][self.pos:self.pos + n] = block[name]
        self.pos += n
        self.k += 1

    def drain(self) -> None:
        """Wait for the pending copies (raises what one of them raised), and do the copies
        planned so far for the chunk at hand: after this the columns hold every sample
        placed, so they may be replaced."""
        pending, self.pending = self.pending, []
        for p in pending:
            p.wait_done()
        _run_copies(self.ops, None, None)
        self.ops.clear()  # the same list the chunk's plan appends to: these copies are done

    def _put_valve(self, pos: int, values: np.ndarray) -> None:
        """Store valve values; the column is uint8 until a value does not fit (then int64, so
        that ingest can report the value as found)."""
        col = self.out[7]
        if col.dtype == np.uint8 and values.size and values.dtype != np.uint8 and (
                values.min() < 0 or values.max() > 255):
            self.drain()  # pending copies write into the column about to be replaced
            wide = np.empty(self.capacity, dtype=np.int64)
            wide[:self.pos] = col[:self.pos]
            self.out[7] = col = wide
        col[pos:pos + values.size] = values

    def _grow(self, need: int) -> None:
        if need > self.capacity:  # not for a valid file: the bound holds for every encoding
            self.drain()
            self.capacity = max(need, 2 * self.capacity)
            for number in _FIELD_ORDER:
                grown = np.empty(self.capacity, dtype=self.out[number].dtype)
                grown[:self.pos] = self.out[number][:self.pos]
                self.out[number] = grown

    def finish(self) -> dict[str, np.ndarray]:
        self.drain()
        n = self.pos
        return {name: self.out[number][:n] for number, name in _BLOCK_NAMES.items()}


def _run_copies(ops: list, buffers: _BufferPool | None, held, hot: bool = False) -> None:
    """Do a chunk's copies into the output columns, then give its buffer back (`hot`: in
    the worker thread that decompressed the chunk)."""
    for dst, src in ops:
        dst[...] = src
    if buffers is not None:
        buffers.put(held, hot)


class _SampleSink:
    """Parses the JSON messages of each chunk in one pyarrow call (newline-delimited JSON)."""

    def __init__(self, w: _Walk, cid: int, buffers: _BufferPool | None = None):
        import pyarrow as pa
        import pyarrow.json as pj

        self.pa, self.pj = pa, pj
        self.w, self.cid = w, cid
        self.fields = [pa.field(name, pa.float64()) for name in SIGNALS] + [
            pa.field("valve", pa.int64())]
        self.parse = pj.ParseOptions(explicit_schema=pa.schema(self.fields),
                                     unexpected_field_behavior="ignore",
                                     newlines_in_values=False)
        # Columns allocated for an upper bound of the message count (a message record takes
        # at least 31 + 2 bytes); untouched pages cost no memory.
        bound = sum(c.uncompressed_size for c in w.chunks) + sum(len(m[2]) + 33 for m in
                                                                 w.loose_messages)
        self.capacity = bound // 33 + 1
        self.out = {"t_ns": np.empty(self.capacity, dtype=np.int64),
                    **{name: np.empty(self.capacity, dtype=np.float64) for name in SIGNALS},
                    "valve": np.empty(self.capacity, dtype=np.int64)}
        self.count = 0
        self.good_uncompressed = 0
        self.buffers = buffers

    def add(self, records, msgs, usize: int, where: str, held=None,
            handoff: "_Handoff | None" = None) -> None:
        """As _BlockSink.add; the messages are parsed and copied before it returns."""
        if handoff is not None:
            handoff.give(None)
        try:
            self._add(records, msgs, usize, where)
        finally:
            if self.buffers is not None:
                self.buffers.put(held)

    def drain(self) -> None:
        pass

    def _add(self, records, msgs, usize: int, where: str) -> None:
        self.good_uncompressed += usize
        cid = self.cid
        if records is None:
            mine = [(m[1], m[2]) for m in msgs if m[0] == cid]
        else:
            records = bytes(records)  # slices of bytes are cheaper than of a memoryview
            mine = [(m[1], records[m[2]:m[3]]) for m in msgs if m[0] == cid]
        if not mine:
            return
        batch = [m[1] for m in mine]
        blob = b"\n".join(batch)
        pa, pj = self.pa, self.pj
        try:
            if b"\n" in blob.replace(b"\n", b"", len(batch) - 1) or b"\r" in blob:
                raise ValueError("a message holds a line break")
            table = pj.read_json(pa.py_buffer(blob), parse_options=self.parse,
                                 read_options=pj.ReadOptions(use_threads=False,
                                                             block_size=len(blob) + 1))
            if table.num_rows != len(batch):
                raise ValueError(f"{table.num_rows} rows for {len(batch)} messages")
        except (pa.ArrowInvalid, ValueError) as exc:
            bad = _first_bad_json(batch)
            raise InputFileError(self.w.path, f"sample message {bad + self.count} ({where}) "
                                              f"is not a valid RigSample JSON object "
                                              f"({exc})") from None
        k = len(batch)
        self._grow(self.count + k)
        sl = slice(self.count, self.count + k)
        self.out["t_ns"][sl] = np.fromiter((m[0] for m in mine), dtype=np.uint64,
                                           count=k).view(np.int64)
        for i, f in enumerate(self.fields):
            col = table.column(i)
            if f.name == "valve":
                if col.null_count:
                    nulls = np.concatenate([c.is_null().to_numpy(zero_copy_only=False)
                                            for c in col.chunks])
                    raise InputFileError(self.w.path, f"sample message "
                                                      f"{self.count + int(np.flatnonzero(nulls)[0])}"
                                                      " has no valve value")
                self.out["valve"][sl] = col.to_numpy()
            else:
                self.out[f.name][sl] = col.to_numpy()  # nulls (dropouts) become NaN
        self.count += k

    def _grow(self, need: int) -> None:
        if need > self.capacity:
            self.capacity = max(need, 2 * self.capacity)
            for name, col in self.out.items():
                grown = np.empty(self.capacity, dtype=col.dtype)
                grown[:self.count] = col[:self.count]
                self.out[name] = grown

    def finish(self) -> dict[str, np.ndarray]:
        return {name: col[:self.count] for name, col in self.out.items()}


def _first_bad_json(batch: list[bytes]) -> int:
    for i, data in enumerate(batch):
        try:
            obj = json.loads(bytes(data))
        except ValueError:
            return i
        if not isinstance(obj, dict):
            return i
    return 0


def read_mcap(stream: BinaryIO, path: str = "<stream>", *, threads: int = DEFAULT_THREADS) -> LogRun:
    """Read an MCAP rig log (block or sample layout) from a binary stream into a `LogRun`.

    Complete chunks are kept even when the file is truncated or a chunk is damaged; every
    skipped part is listed in `LogRun.damage` and sized in `samples_lost_estimate`. Pressures
    of a sample-layout file with ``pressure_reference=gauge`` are converted to absolute with
    meta ``p_atm_pa`` (default 101325 Pa). `path` is only used in messages.

    Raises InputFileError if the stream is not MCAP, holds no rig channel, has an unknown
    schema, a malformed block/sample message, or an unknown pressure reference.
    """
    buf = _buffer(stream)
    try:
        return _read(buf, path, threads)
    finally:
        if isinstance(buf, mmap.mmap):
            try:
                buf.close()
            except BufferError:
                pass  # arrays still view the map; it is closed when they go


def _buffer(stream: BinaryIO):
    try:
        fileno = stream.fileno()
    except (AttributeError, OSError, ValueError):
        fileno = None
    if fileno is not None:
        import os
        size = os.fstat(fileno).st_size
        if size > 0:
            return mmap.mmap(fileno, 0, access=mmap.ACCESS_READ)
        return b""
    return stream.read()


def _read(buf, path: str, threads: int) -> LogRun:
    w = _walk(buf, path)
    sink, pending = None, []
    buffers = _BufferPool()
    pool = ThreadPoolExecutor(threads) if threads > 1 and len(w.chunks) > 1 else None
    fast = _FastPath(len(w.chunks)) if pool is not None else None
    sources = _stream_chunks(w, pool, threads, buffers, fast)
    loose = [(0, None, [(c, t, bytes(d)) for c, t, d in w.loose_messages], "outside chunks")]
    w.loose_messages = []

    def place(sink, item, handoff=None):
        """Add a chunk's messages at its place in the chain (block layout with workers)."""
        usize, records, msgs, where, held, index = item
        if fast is None or not isinstance(sink, _BlockSink) or index is None:
            sink.add(records, msgs, usize, where, held, handoff)
            return
        sink.pos = start = fast.chain.start(index)
        sink.add(records, msgs, usize, where, held, handoff)
        fast.chain.set_count(index, sink.pos - start)

    try:
        for chunk, records, msgs, held, handoff in sources:
            index = handoff.index if handoff is not None else None
            if handoff is not None and handoff.placed is not None:
                sink.take_placed(handoff, chunk.uncompressed_size)  # its worker copies it
                continue
            item = (chunk.uncompressed_size, records, msgs, f"chunk at byte {chunk.offset}",
                    held, index)
            if sink is None:
                if not any(ch[1] in RIG_TOPICS for ch in w.channels.values()):
                    if handoff is not None:
                        handoff.give(None)  # copied here later: the buffer stays with us
                    pending.append(item)  # channel record not seen yet: keep its buffer
                    continue
                sink = _make_sink(w, buffers)
                for p in pending:
                    place(sink, p)
                pending = []
                if fast is not None and isinstance(sink, _BlockSink) and sink.fast_ok:
                    fast.sink = sink  # from now on, workers place the chunks they can
            # gives `held` back when done; with the handoff, the chunk's worker copies
            place(sink, item, handoff)
        if sink is None:
            sink = _make_sink(w, buffers)  # raises if there is no rig channel
            for p in pending:
                place(sink, p)
        if fast is not None and isinstance(sink, _BlockSink):
            sink.pos = fast.chain.start(len(w.chunks))  # every chunk is placed
        for usize, records, msgs, where in loose:
            sink.add(records, msgs, usize, where)
        cols = sink.finish()  # waits for the copies still running
    finally:
        sources.close()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    layout = "mcap-block" if isinstance(sink, _BlockSink) else "mcap-sample"
    cid = sink.cid
    n, good_uncompressed = cols["t_ns"].size, sink.good_uncompressed
    del sink, pending, sources
    notes = []
    meta = dict(w.meta or {})
    if w.meta is None:
        notes.append("no 'run' metadata record")
    if w.meta_records > 1:
        notes.append(f"{w.meta_records} 'run' metadata records; the first is used")
    if w.crc_missing:
        notes.append(f"{w.crc_missing} chunk(s) without CRC: bit errors there cannot be detected")
    other = sorted({ch[1] for c, ch in w.channels.items() if c != cid})
    if other:
        notes.append(f"other channels ignored: {', '.join(other)}")
    signals = {name: cols[name].astype(np.float64, copy=False) for name in SIGNALS}
    if layout == "mcap-sample":
        reference = w.channels[cid][3].get("pressure_reference", "")
        if reference not in mcap_sample.PRESSURE_REFERENCES:
            raise InputFileError(path, f"channel {mcap_sample.CHANNEL_TOPIC} has "
                                       f"pressure_reference={reference!r}; expected 'absolute' "
                                       "or 'gauge'")
        if reference == "gauge":
            p_atm = p_atm_from_meta(meta, path)
            for name in mcap_sample.PRESSURE_FIELDS:
                signals[name] = signals[name] + p_atm
            notes.append(f"gauge pressures converted with p_atm_pa={p_atm:g}")
    lost = 0
    if w.damage:
        # Estimate the samples in the damaged parts from the good chunks' bytes per sample.
        # Compression ratio over all chunks found (file bytes per uncompressed byte).
        per_sample = good_uncompressed / n if n and good_uncompressed else None
        if per_sample:
            file_bytes = sum(len(c.data) for c in w.chunks) or 1
            declared = sum(c.uncompressed_size for c in w.chunks) or 1
            unsized = w.lost_bytes * declared / file_bytes
            lost = int(round((w.lost_uncompressed + unsized) / per_sample))
        else:
            lost = 1  # nothing readable to size the damage with: at least one sample lost
    return LogRun(format=layout, meta=meta, t_ns=cols["t_ns"].astype(np.int64, copy=False),
                  t_absolute=True, signals=signals,
                  valve=cols["valve"], damage=w.damage,
                  samples_lost_estimate=lost, notes=notes)

