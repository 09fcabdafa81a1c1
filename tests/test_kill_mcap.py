"""pipeline/formats/mcap_read.py on files written by the official mcap writer (issue 28
item 5: the seed-1 mutation draw's survivors, docs/mutation.md)."""
from __future__ import annotations

import io

import numpy as np
from mcap.writer import Writer

from pipeline.formats import rigblock
from pipeline.formats.mcap_read import read_mcap
from test_ingest_support import synthetic_run


def _unchunked(meta, cols, per: int = 250) -> bytes:
    """The official writer without chunks: every block a loose message record."""
    buf = io.BytesIO()
    w = Writer(buf, use_chunking=False)
    w.start(profile="", library="a lab's logger")
    w.add_metadata("run", meta)
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                            data=rigblock.file_descriptor_set())
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    n = cols["t_ns"].size
    for a in range(0, n, per):
        b = {k: cols[k][a:a + per] for k in rigblock.FIELD_NAMES}
        w.add_message(channel_id=cid, log_time=int(b["t_ns"][0]),
                      publish_time=int(b["t_ns"][0]), data=rigblock.encode_block(b))
    w.finish()
    return buf.getvalue()


def test_a_truncated_file_of_loose_messages_estimates_at_least_one_sample_lost():
    """No chunk was read (loose messages only), so there is no bytes-per-sample to size the
    damage with: the estimate is the floor of one sample, not a division by zero (seed-1
    survivor mcap_read.py:713, `or` -> `and`)."""
    meta, cols = synthetic_run(2000, rng=np.random.default_rng(41))
    data = _unchunked(meta, cols)
    whole = read_mcap(io.BytesIO(data), "loose.mcap")
    assert whole.damage == [] and whole.n_samples == 2000
    cut = data[:len(data) // 2]                  # inside a message, long before the summary
    run = read_mcap(io.BytesIO(cut), "loose.mcap")
    assert run.damage and 0 < run.n_samples < 2000
    assert np.array_equal(run.t_ns, cols["t_ns"][:run.n_samples])
    assert run.samples_lost_estimate == 1
