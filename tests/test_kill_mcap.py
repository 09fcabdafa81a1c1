"""pipeline/formats/mcap_read.py on files written by the official mcap writer (issue 28
item 5: the seed-1 mutation draw's survivors, docs/mutation.md)."""
from __future__ import annotations

import io
import re

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from pipeline.errors import InputFileError
from pipeline.formats import rigblock
from pipeline.formats.mcap_read import read_mcap
from test_formats_mcap import _rigblock_class
from test_ingest_support import official_block_writer, synthetic_run


def _unchunked(meta, cols, per: int = 250) -> bytes:
    """The official writer without chunks: every block a loose message record."""
    buf = io.BytesIO()
    w, cid = official_block_writer(buf, meta, use_chunking=False,
                                   start=dict(profile="", library="a lab's logger"))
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


# --- the seed-2 draw's survivors


def _sample_file(messages: list[bytes]) -> bytes:
    """A sample-layout file (JSON messages) of the official writer, absolute pressures."""
    meta, _ = synthetic_run(10)
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start()
    w.add_metadata("run", meta)
    sid = w.register_schema(name="aircap.RigSample", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/rig/sample", message_encoding="json", schema_id=sid,
                             metadata={"pressure_reference": "absolute"})
    for i, m in enumerate(messages):
        w.add_message(channel_id=cid, log_time=i, publish_time=i, data=m)
    w.finish()
    return buf.getvalue()


GOOD = b'{"x_m": 0.1, "p_a_pa": 2e5, "p_b_pa": 2e5, "p_s_pa": 6e5, "valve": 1}'


@pytest.mark.parametrize("valve, problem", [
    (b'"x"', "field 'valve' holds 'x': RigSample's valve is an integer"),
    (b"1.5", "field 'valve' holds 1.5: RigSample's valve is an integer"),
    (b"1180591620717411303424", "field 'valve' holds 1180591620717411303424, beyond a 64-bit "
                                "integer")])
def test_the_bad_sample_message_is_named_with_its_field(valve, problem):
    """Message 6 of 10 is bad: the error names message 6 and its field, not the first message
    (seed-2 survivor mcap_read.py:597, `and` -> `or`, named message 0's x_m; a valve beyond
    int64, which json reads and arrow does not, was named as message 0 before session 9)."""
    bad = GOOD.replace(b'"valve": 1', b'"valve": ' + valve)
    data = _sample_file([GOOD] * 6 + [bad] + [GOOD] * 3)
    with pytest.raises(InputFileError, match=r"sample message 6 \(.*\) is not a valid RigSample "
                                             r"JSON object \(" + re.escape(problem)):
        read_mcap(io.BytesIO(data), "s.mcap")


def test_a_message_json_reads_but_arrow_does_not_is_still_an_input_file_error():
    """A key written twice (json keeps the last, arrow refuses the row): no one message is
    found bad by its fields, and the file is still refused by name, arrow's row in the text
    (seed-2 survivor mcap_read.py:579, `_first_bad`'s fallback 0 -> None, crashed with a
    TypeError). The message number said is then 0, not 6: left as it is (docs/mutation.md)."""
    bad = GOOD.replace(b'"valve": 1', b'"valve": 1, "valve": 0')
    with pytest.raises(InputFileError, match=r"is not a valid RigSample JSON object \(.*row 6"):
        read_mcap(io.BytesIO(_sample_file([GOOD] * 6 + [bad] + [GOOD] * 3)), "s.mcap")


def test_block_valves_above_a_byte_come_through_as_found():
    """255 fits the uint8 column, 256 does not: it is kept as found (int64), not wrapped to 0
    (seed-2 survivor mcap_read.py:486, the bound 255 -> 256)."""
    meta, cols = synthetic_run(6, rng=np.random.default_rng(43))
    for valves, dtype in (([0, 1, 255, 1, 0, 1], np.uint8), ([0, 1, 256, 1, 0, 255], np.int64)):
        c = dict(cols, valve=np.array(valves, dtype=np.int64))
        buf = io.BytesIO()
        w, cid = official_block_writer(buf, meta)
        msg = _rigblock_class()(**{k: c[k].tolist() for k in rigblock.FIELD_NAMES})
        w.add_message(channel_id=cid, log_time=int(c["t_ns"][0]), publish_time=int(c["t_ns"][0]),
                      data=msg.SerializeToString())    # the protobuf library's encoding
        w.finish()
        run = read_mcap(io.BytesIO(buf.getvalue()), "v.mcap")
        assert run.valve.tolist() == valves and run.valve.dtype == dtype


def test_a_clean_official_file_reads_without_notes_and_a_second_run_record_is_one_note():
    """Notes are findings: a file of the official writer with one 'run' metadata record and
    good samples has none; a second 'run' record adds exactly the one that says so (session
    10, item 3: the seed-101 population survivor mcap_read.py:672, `> 1` -> `>= 1`, noted
    one record as repeated)."""
    run = read_mcap(io.BytesIO(_sample_file([GOOD] * 5)), "s.mcap")
    assert run.notes == [] and run.meta["run_id"] == "syn-01"
    meta, _ = synthetic_run(10)
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start()
    w.add_metadata("run", meta)
    w.add_metadata("run", dict(meta, run_id="other"))
    sid = w.register_schema(name="aircap.RigSample", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/rig/sample", message_encoding="json", schema_id=sid,
                             metadata={"pressure_reference": "absolute"})
    for i in range(5):
        w.add_message(channel_id=cid, log_time=i, publish_time=i, data=GOOD)
    w.finish()
    run = read_mcap(io.BytesIO(buf.getvalue()), "s.mcap")
    assert run.notes == ["2 'run' metadata records; the first is used"]
    assert run.meta["run_id"] == "syn-01"
