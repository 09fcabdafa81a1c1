"""Writing the canonical MCAP block layout (rig-log-format.md, section 1).

Readers live in pipeline.formats.mcap_read (ingest). Writers take a binary stream, not a path.
"""
from __future__ import annotations

from typing import BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from pipeline.formats import rigblock

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}


def write_block_mcap(stream: BinaryIO, meta: dict[str, str], columns: dict[str, np.ndarray], *,
                     samples_per_block: int = 1000, chunk_size: int = 1024 * 1024,
                     compression: str = "zstd") -> int:
    """Write one run as an MCAP file in the block layout; return the number of messages.

    meta: run metadata (all values become strings). columns: equal-length arrays keyed by
    rigblock.FIELD_NAMES, `t_ns` int64 ns since the epoch, strictly increasing.
    """
    t_ns = np.asarray(columns["t_ns"], dtype=np.int64)
    if t_ns.size and not np.all(np.diff(t_ns) > 0):
        raise ValueError("t_ns is not strictly increasing")
    if samples_per_block < 1:
        raise ValueError(f"samples_per_block={samples_per_block} must be at least 1")
    writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression])
    writer.start(profile="", library="aircap")
    writer.add_metadata("run", {str(k): str(v) for k, v in meta.items()})
    schema_id = writer.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                                       data=rigblock.file_descriptor_set())
    channel_id = writer.register_channel(topic=rigblock.CHANNEL_TOPIC,
                                         message_encoding="protobuf", schema_id=schema_id)
    n_messages = 0
    for start in range(0, t_ns.size, samples_per_block):
        stop = min(start + samples_per_block, t_ns.size)
        block = {name: np.asarray(columns[name])[start:stop] for name in rigblock.FIELD_NAMES}
        block["t_ns"] = t_ns[start:stop]
        log_time = int(t_ns[start])
        writer.add_message(channel_id=channel_id, log_time=log_time, publish_time=log_time,
                           data=rigblock.encode_block(block), sequence=n_messages)
        n_messages += 1
    writer.finish()
    return n_messages
