"""MCAP of other loggers through a rig profile (issue 26, item 2): a ROS 2 bag written by
rosbags (a writer the project did not write; cdr decoded by mcap-ros2-support), aircap.RigBlock
on a foreign topic encoded by the protobuf runtime, JSON samples with foreign field names, and
the rejections that name the topic or field.

The signals are the SYNTHETIC emulated run emu-01_20261212T0300_cyclic_atmosphere (first 6.5
s, every 5th sample).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.writer import Writer

from pipeline.formats import rigblock
from pipeline.formats.parquet import read_run
from pipeline.formats.profile import parse_profile
from pipeline.formats.rigmap import join_on_time
from pipeline.formats.sniff import read_log
from pipeline.ingest import IngestParams, ingest_paths
from pipeline.stages import ingest as stage

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "raw/emulated/emu-01_20261212T0300_cyclic_atmosphere.mcap"
T0_NS = 1_797_000_000_000_000_000


@pytest.fixture(scope="module")
def source():
    run = read_log(SOURCE)
    keep = slice(0, 3251, 5)
    t_ns = run.t_ns[keep] - run.t_ns[0] + T0_NS
    meta = {k: run.meta[k] for k in ("rig_id", "experiment", "exhaust", "supply_gauge_pa",
                                     "stroke_m", "p_atm_pa", "source")}
    return t_ns, {k: v[keep] for k, v in run.signals.items()}, run.valve[keep], meta


def sidecar(log: Path, meta: dict, run_id: str) -> None:
    log.with_name(log.name + ".run.yaml").write_text(
        yaml.safe_dump({**meta, "run_id": run_id, "notes": "SYNTHETIC (emulated run)"}))


# --------------------------------------------------------------------------- ROS 2

def write_ros2_bag(folder: Path, t_ns, sig, valve, *, pressure_lag_ns=300_000) -> Path:
    """A rosbag2 bag in MCAP storage written by rosbags: /joint_states (JointState position),
    /cylinder/pressure_{a,b,supply} (FluidPressure, Pa), /cylinder/valve_cmd (Bool, on change
    only). Pressures are stamped `pressure_lag_ns` after the positions."""
    from rosbags.rosbag2 import StoragePlugin, Writer as BagWriter
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    FluidPressure = ts.types["sensor_msgs/msg/FluidPressure"]
    Bool = ts.types["std_msgs/msg/Bool"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    empty = np.zeros(0, np.float64)
    with BagWriter(folder, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        joints = w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts)
        press = {k: w.add_connection(f"/cylinder/pressure_{k}", FluidPressure.__msgtype__,
                                     typestore=ts) for k in ("a", "b", "supply")}
        cmd = w.add_connection("/cylinder/valve_cmd", Bool.__msgtype__, typestore=ts)
        last = None
        for i, t in enumerate(t_ns.tolist()):
            h = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="cyl")
            if valve[i] != last:
                w.write(cmd, t, ts.serialize_cdr(Bool(data=bool(valve[i])), Bool.__msgtype__))
                last = valve[i]
            js = JointState(header=h, name=["piston"], position=np.array([sig["x_m"][i]]),
                            velocity=empty, effort=empty)
            w.write(joints, t, ts.serialize_cdr(js, JointState.__msgtype__))
            for k, field in (("a", "p_a_pa"), ("b", "p_b_pa"), ("supply", "p_s_pa")):
                msg = FluidPressure(header=h, fluid_pressure=float(sig[field][i]), variance=0.0)
                w.write(press[k], t + pressure_lag_ns, ts.serialize_cdr(
                    msg, FluidPressure.__msgtype__))
    return next(folder.glob("*.mcap"))


def test_ros2_bag_reads_with_the_shipped_profile(tmp_path, source, capsys):
    t_ns, sig, valve, meta = source
    bag = write_ros2_bag(tmp_path / "bag", t_ns, sig, valve)
    sidecar(bag, meta, "emu-01_ros2_bag")
    out = tmp_path / "out"
    parser = __import__("argparse").ArgumentParser()
    stage.add_arguments(parser)
    status = stage.run(parser.parse_args([str(bag), "--out", str(out), "--profile", "ros2"]))
    assert status == 0, capsys.readouterr().err
    meta_out, samples = read_run(out / "runs/emu-01_ros2_bag.parquet")
    assert meta_out["ingest_format"] == "profile-ros2"
    assert len(samples) == t_ns.size
    np.testing.assert_allclose(samples["x_m"], sig["x_m"], rtol=0, atol=1e-12)
    for p in ("p_a_pa", "p_b_pa", "p_s_pa"):   # 0.3 ms off: joined within 1 ms
        np.testing.assert_allclose(samples[p], sig[p], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(samples["valve"], valve)   # held between the changes


def test_ros2_join_tolerance_is_applied(tmp_path, source):
    """Pressures stamped 2 ms after the positions are not joined at join.tolerance_ms: 1 (the
    run is rejected for its dropouts, saying so); at 3 ms they are."""
    t_ns, sig, valve, meta = source
    bag = write_ros2_bag(tmp_path / "bag", t_ns, sig, valve, pressure_lag_ns=2_000_000)
    sidecar(bag, meta, "emu-01_ros2_lag")
    prof = parse_profile("dialect: ros2\n", "p.yaml")
    run = read_log(bag, profile=prof)
    assert np.isnan(run.signals["p_a_pa"]).all()
    assert any("have no value within join.tolerance_ms=1.0" in n for n in run.notes)
    run = read_log(bag, profile=parse_profile("dialect: ros2\njoin: {tolerance_ms: 3}\n", "p"))
    np.testing.assert_allclose(run.signals["p_a_pa"], sig["p_a_pa"], atol=1e-9)
    # the messages' own header stamps (equal for all topics here) instead of the log times
    run = read_log(bag, profile=parse_profile("dialect: ros2\ntime: {field: header.stamp}\n"
                                              "join: {tolerance_ms: 0}\n", "p"))
    np.testing.assert_allclose(run.signals["p_a_pa"], sig["p_a_pa"], atol=1e-9)


def test_join_on_time_nearest_within_tolerance():
    base = np.array([0, 10, 20, 30], np.int64)
    vals, unmatched = join_on_time(base, np.array([1, 14, 29, 100], np.int64),
                                   np.array([1.0, 2.0, 3.0, 4.0]), 4)
    np.testing.assert_array_equal(vals, [1.0, 2.0, np.nan, 3.0])
    assert unmatched == 1


def test_ros2_topic_missing_names_the_key_and_lists_topics(tmp_path, source):
    t_ns, sig, valve, meta = source
    bag = write_ros2_bag(tmp_path / "bag", t_ns[:60], {k: v[:60] for k, v in sig.items()},
                         valve[:60])
    prof = parse_profile("dialect: ros2\ncolumns:\n  p_s_pa: {topic: /supply, field: "
                         "fluid_pressure, unit: Pa, reference: absolute}\n", "p.yaml")
    with pytest.raises(Exception) as exc:
        read_log(bag, profile=prof)
    msg = str(exc.value)
    assert "'/supply' (columns.p_s_pa.topic in the profile)" in msg
    assert "/cylinder/pressure_supply (cdr, sensor_msgs/msg/FluidPressure)" in msg
    prof = parse_profile("dialect: ros2\ncolumns:\n  x_m: {topic: /joint_states, field: "
                         "'pos[0]', unit: m}\n", "p.yaml")
    with pytest.raises(Exception, match=r"no field 'pos' \(columns.x_m.field.*its fields: "
                                         r"effort, header, name, position, velocity"):
        read_log(bag, profile=prof)


def test_ros2_bag_without_a_profile_is_rejected_with_what_to_write(tmp_path, source):
    t_ns, sig, valve, meta = source
    bag = write_ros2_bag(tmp_path / "bag", t_ns[:60], {k: v[:60] for k, v in sig.items()},
                         valve[:60])
    row = ingest_paths([bag], tmp_path / "out", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected"
    assert "/joint_states (cdr, sensor_msgs/msg/JointState)" in row["reason"]
    assert "dialect: ros2" in row["reason"] and "columns: {x_m: {topic:" in row["reason"]


# --------------------------------------------------------------------------- Foxglove

def _rigblock_class():
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(rigblock.file_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(rigblock.SCHEMA_NAME))


def test_rigblock_on_a_foreign_topic(tmp_path, source):
    """The correct aircap.RigBlock on /rig0/block, encoded by the protobuf runtime, 100
    samples a message: read through a profile naming the topic and time.field."""
    t_ns, sig, valve, meta = source
    RigBlock = _rigblock_class()
    path = tmp_path / "rig0.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="foxglove-like")
        w.add_metadata("run", {**meta, "run_id": "emu-01_rig0_block"})
        sid = w.register_schema(name=rigblock.SCHEMA_NAME, encoding="protobuf",
                                data=rigblock.file_descriptor_set())
        cid = w.register_channel(topic="/rig0/block", message_encoding="protobuf", schema_id=sid)
        for a in range(0, t_ns.size, 100):
            sl = slice(a, a + 100)
            msg = RigBlock(t_ns=t_ns[sl].tolist(), valve=valve[sl].astype(int).tolist(),
                           **{k: sig[k][sl].tolist() for k in ("x_m", "p_a_pa", "p_b_pa",
                                                                 "p_r_pa", "p_s_pa")})
            w.add_message(channel_id=cid, log_time=int(t_ns[a]), publish_time=int(t_ns[a]),
                          data=msg.SerializeToString())
        w.finish()
    row = ingest_paths([path], tmp_path / "plain", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected" and "/rig0/block (protobuf, aircap.RigBlock)" in row["reason"]
    cols = "\n".join(f"  {k}: {{topic: /rig0/block, field: {k}, unit: "
                     f"{'m' if k == 'x_m' else 'Pa, reference: absolute'}}}"
                     for k in ("x_m", "p_a_pa", "p_b_pa", "p_s_pa"))
    prof = parse_profile(f"dialect: mcap\ntime: {{field: t_ns}}\ncolumns:\n{cols}\n"
                         "  valve: {topic: /rig0/block, field: valve}\n", "p.yaml")
    summary = ingest_paths([path], tmp_path / "out", IngestParams(), profile=prof)
    row = summary.inventory.iloc[0]
    assert row["status"] == "ok", row["reason"]
    _, samples = read_run(tmp_path / "out" / row["run_file"])
    np.testing.assert_array_equal(samples["x_m"], sig["x_m"])
    np.testing.assert_array_equal(samples["p_b_pa"], sig["p_b_pa"])
    np.testing.assert_array_equal(samples["valve"], valve)


def _json_mcap(path: Path, t_ns, messages: list[dict], meta: dict, topic="/rig/sample",
               schema="aircap.RigSample"):
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="foxglove-like")
        w.add_metadata("run", meta)
        sid = w.register_schema(name=schema, encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid,
                                 metadata={"pressure_reference": "absolute"})
        for t, m in zip(t_ns.tolist(), messages):
            w.add_message(channel_id=cid, log_time=t, publish_time=t, data=json.dumps(m).encode())
        w.finish()


def test_sample_topic_with_foreign_field_names(tmp_path, source):
    """/rig/sample with fields position, pA, pB, pS, valve: without a profile the rejection
    lists the fields found and the profile keys; with one the run reads."""
    t_ns, sig, valve, meta = source
    msgs = [{"position": sig["x_m"][i] * 1e3, "pA": sig["p_a_pa"][i] / 1e5,
             "pB": sig["p_b_pa"][i] / 1e5, "pS": sig["p_s_pa"][i] / 1e5,
             "valve": int(valve[i])} for i in range(t_ns.size)]
    path = tmp_path / "lab.mcap"
    _json_mcap(path, t_ns, msgs, {**meta, "run_id": "emu-01_lab_json"})
    row = ingest_paths([path], tmp_path / "plain", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected"
    assert "holds the fields pA, pB, pS, position, valve: no x_m" in row["reason"]
    assert "columns: {x_m: {topic: /rig/sample, field: <name>" in row["reason"]
    prof = parse_profile("""
dialect: mcap
columns:
  x_m:    {topic: /rig/sample, field: position, unit: mm}
  p_a_pa: {topic: /rig/sample, field: pA, unit: bar, reference: absolute}
  p_b_pa: {topic: /rig/sample, field: pB, unit: bar, reference: absolute}
  p_s_pa: {topic: /rig/sample, field: pS, unit: bar, reference: absolute}
  valve:  {topic: /rig/sample, field: valve}
""", "p.yaml")
    row = ingest_paths([path], tmp_path / "out", IngestParams(), profile=prof).inventory.iloc[0]
    assert row["status"] == "ok", row["reason"]
    _, samples = read_run(tmp_path / "out" / row["run_file"])
    np.testing.assert_allclose(samples["x_m"], sig["x_m"], atol=1e-12)
    # another logger's schema on the rig's topic: the rejection points to a profile too
    other = tmp_path / "other.mcap"
    _json_mcap(other, t_ns, msgs, {**meta, "run_id": "emu-01_lab_other"}, schema="lab.Sample")
    row = ingest_paths([other], tmp_path / "o", IngestParams()).inventory.iloc[0]
    assert "schema 'lab.Sample'" in row["reason"] and "rig profile naming its fields" in row["reason"]
    row = ingest_paths([other], tmp_path / "o2", IngestParams(), profile=prof).inventory.iloc[0]
    assert row["status"] == "ok", row["reason"]
    np.testing.assert_allclose(samples["p_a_pa"], sig["p_a_pa"], rtol=1e-12)


def test_valve_written_as_float_names_the_field(tmp_path, source):
    t_ns, sig, valve, meta = source
    msgs = [{k: float(sig[k][i]) for k in ("x_m", "p_a_pa", "p_b_pa", "p_s_pa")}
            | {"valve": float(valve[i])} for i in range(t_ns.size)]
    path = tmp_path / "float_valve.mcap"
    _json_mcap(path, t_ns, msgs, {**meta, "run_id": "emu-01_float_valve"})
    row = ingest_paths([path], tmp_path / "out", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected"
    assert "sample message 0" in row["reason"]
    assert "field 'valve' holds 0.0: RigSample's valve is an integer, 0 or 1" in row["reason"]
