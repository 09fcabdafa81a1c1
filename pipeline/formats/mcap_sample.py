"""The MCAP sample layout (rig-log-format.md, section 2): one JSON message per sample.

Channel ``/rig/sample`` (message encoding ``json``, schema ``aircap.RigSample`` of encoding
``jsonschema``); the channel metadata ``pressure_reference`` says whether pressures are
``absolute`` or ``gauge``. A NaN value is written as a missing field (a sensor dropout), which
is what the format allows. The reader lives in pipeline.formats.mcap_read.
"""
from __future__ import annotations

import json
from typing import BinaryIO

import numpy as np
from mcap.writer import Writer

from pipeline.formats.mcap_block import COMPRESSION
from pipeline.schema import p_atm_pa

SCHEMA_NAME = "aircap.RigSample"
CHANNEL_TOPIC = "/rig/sample"
VALUE_FIELDS = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")
PRESSURE_FIELDS = ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")
PRESSURE_REFERENCES = ("absolute", "gauge")

JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": SCHEMA_NAME,
    "type": "object",
    "properties": {
        "x_m": {"type": "number", "description": "piston position from the retracted end, m"},
        "p_a_pa": {"type": "number", "description": "chamber A pressure, Pa (see pressure_reference)"},
        "p_b_pa": {"type": "number", "description": "chamber B pressure, Pa"},
        "p_r_pa": {"type": "number", "description": "reservoir pressure, Pa"},
        "p_s_pa": {"type": "number", "description": "supply pressure, Pa"},
        "valve": {"type": "integer", "enum": [0, 1], "description": "1 = extend, 0 = retract"},
    },
}


def write_sample_mcap(stream: BinaryIO, meta: dict[str, str], columns: dict[str, np.ndarray], *,
                      pressure_reference: str = "absolute", compression: str = "zstd",
                      chunk_size: int = 1024 * 1024) -> int:
    """Write one run as an MCAP file in the sample layout; return the number of messages.

    meta: run metadata (values become strings). columns: equal-length arrays ``t_ns`` (int64 ns
    since the epoch, strictly increasing), ``x_m`` (m), ``p_a_pa``, ``p_b_pa``, ``p_r_pa``,
    ``p_s_pa`` (absolute Pa; NaN = no value) and ``valve`` (0/1). With
    ``pressure_reference="gauge"`` pressures are written as gauge, relative to meta ``p_atm_pa``
    (default 101325 Pa). Raises ValueError on a bad reference, compression, unequal lengths,
    non-increasing time or valve values other than 0/1.
    """
    if pressure_reference not in PRESSURE_REFERENCES:
        raise ValueError(f"pressure_reference={pressure_reference!r}; expected one of "
                         f"{PRESSURE_REFERENCES}")
    if compression not in COMPRESSION:
        raise ValueError(f"compression={compression!r}; expected one of {tuple(COMPRESSION)}")
    t_ns = np.asarray(columns["t_ns"], dtype=np.int64)
    n = t_ns.size
    if n and not np.all(np.diff(t_ns) > 0):
        raise ValueError("t_ns is not strictly increasing")
    valve = np.asarray(columns["valve"])
    if valve.shape != (n,) or (n and not np.isin(valve, (0, 1)).all()):
        raise ValueError("valve must have the length of t_ns and hold only 0 and 1")
    offset = 0.0
    if pressure_reference == "gauge":
        offset = p_atm_pa(meta)
    values = {}
    for name in VALUE_FIELDS:
        arr = np.asarray(columns[name], dtype=np.float64)
        if arr.shape != (n,):
            raise ValueError(f"column {name} has shape {arr.shape}; expected ({n},)")
        values[name] = arr - offset if name in PRESSURE_FIELDS else arr
    # Python floats/ints once, up front: much faster than numpy scalars per message.
    lists = {name: values[name].tolist() for name in VALUE_FIELDS}
    valve_list = valve.astype(np.int64).tolist()
    t_list = t_ns.tolist()

    writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression])
    writer.start(profile="", library="aircap")
    writer.add_metadata("run", {str(k): str(v) for k, v in meta.items()})
    schema_id = writer.register_schema(name=SCHEMA_NAME, encoding="jsonschema",
                                       data=json.dumps(JSON_SCHEMA).encode())
    channel_id = writer.register_channel(topic=CHANNEL_TOPIC, message_encoding="json",
                                         schema_id=schema_id,
                                         metadata={"pressure_reference": pressure_reference})
    dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
    for i in range(n):
        msg = {}
        for name in VALUE_FIELDS:
            v = lists[name][i]
            if v == v:  # not NaN: NaN is a dropout, written as a missing field
                msg[name] = v
        msg["valve"] = valve_list[i]
        writer.add_message(channel_id=channel_id, log_time=t_list[i], publish_time=t_list[i],
                           data=dumps(msg).encode(), sequence=i)
    writer.finish()
    return n
