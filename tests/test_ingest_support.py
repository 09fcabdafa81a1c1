"""Synthetic rig runs with known truth, shared by the format and ingest tests."""
from __future__ import annotations

import io

import numpy as np

from pipeline.formats.mcap_block import write_block_mcap

T0_NS = 1_796_112_000_000_000_000  # 2026-12-01T08:00:00Z
P_ATM = 101325.0


def synthetic_run(n: int = 4000, *, rate_hz: float = 1000.0, stroke_m: float = 0.3,
                  reservoir: bool = True, rng=None, run_id: str = "syn-01"):
    """(meta, columns) of a cyclic run: analytic position and pressures, quantized noise.

    Pressures absolute Pa, valve 0/1, t_ns int64 ns since the epoch at `rate_hz`.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    k = np.arange(n)
    t_s = k / rate_hz
    phase = 2 * np.pi * t_s / 2.0
    x = 0.5 * stroke_m * (1 - np.cos(phase)) + rng.normal(0, 1e-5, n)
    # the supplied chamber near supply, the vented one near ambient, switching with the valve
    fill = 0.5 + 0.5 * np.tanh(6 * np.sin(phase))
    p_a = 1.05e5 + 4.8e5 * fill + np.round(rng.normal(0, 300, n), 1)
    p_b = 1.05e5 + 4.8e5 * (1 - fill) + np.round(rng.normal(0, 300, n), 1)
    p_r = (2.0e5 + 1.0e3 * t_s + rng.normal(0, 200, n)) if reservoir else np.full(n, np.nan)
    p_s = 6.01325e5 + rng.normal(0, 300, n)
    columns = {"t_ns": T0_NS + np.rint(k * (1e9 / rate_hz)).astype(np.int64),
               "x_m": np.clip(x, 0.0, stroke_m), "p_a_pa": p_a, "p_b_pa": p_b,
               "p_r_pa": p_r, "p_s_pa": p_s,
               "valve": (np.sin(phase) >= 0).astype(np.int8)}
    meta = {"rig_id": "rig-01", "run_id": run_id, "started_at": "2026-12-01T09:00:00+01:00",
            "experiment": "cyclic", "exhaust": "reservoir" if reservoir else "atmosphere",
            "supply_gauge_pa": "500000", "reservoir_volume_m3": "0.002",
            "stroke_m": f"{stroke_m:g}", "bore_m": "0.032", "p_atm_pa": f"{P_ATM:g}",
            "source": "emulated", "operator": "Ana; <b>x</b>", "custom_key": "kept"}
    if reservoir:
        meta["reservoir_initial_gauge_pa"] = "100000"
    return meta, columns


def official_block_writer(buf, meta, *, start: dict | None = None, **writer_kw):
    """mcap's own Writer (not the project's) on `buf`, started, the run metadata written and the
    rig-block schema and channel registered: (writer, channel id). The caller adds the messages
    and calls finish()."""
    from mcap.writer import Writer

    from pipeline.formats import rigblock

    w = Writer(buf, **writer_kw)
    w.start(**(start or {}))
    w.add_metadata("run", meta)
    sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                            data=rigblock.file_descriptor_set())
    cid = w.register_channel(topic=rigblock.CHANNEL_TOPIC, message_encoding="protobuf",
                             schema_id=sid)
    return w, cid


def block_bytes(meta, columns, **kw) -> bytes:
    buf = io.BytesIO()
    write_block_mcap(buf, meta, columns, **kw)
    return buf.getvalue()


def test_synthetic_run_is_what_it_says():
    meta, cols = synthetic_run(2000, stroke_m=0.25, reservoir=False)
    assert np.all(np.diff(cols["t_ns"]) == 1_000_000)
    assert cols["x_m"].min() >= 0.0 and cols["x_m"].max() <= 0.25
    assert np.isnan(cols["p_r_pa"]).all() and meta["exhaust"] == "atmosphere"
    assert set(np.unique(cols["valve"])) == {0, 1}
