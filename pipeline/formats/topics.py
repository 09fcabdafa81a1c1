"""MCAP files of other loggers read through a rig profile: ROS 2 bags (cdr), Foxglove JSON and
protobuf channels (rig-log-format.md, section 4).

Each rig field names a topic and a field path (``position[0]``, ``fluid_pressure``, ``data``,
``pose.position.x``). Messages are decoded by maintained libraries: ROS 2 cdr by
`mcap_ros2.decoder` (mcap-ros2-support, from the message definitions in the file), protobuf by
`mcap_protobuf.decoder` (from the file's FileDescriptorSet), JSON by `json`. A field that
holds a list per message (a block of samples, like aircap.RigBlock on another topic) gives one
sample per element, with the times from the profile's ``time.field`` on that topic (a topic
whose messages lack that field keeps its log times, noted). Signals on
separate topics are joined on log time (pipeline.formats.rigmap.join_on_time; the valve holds
its last command).

The file is read with mcap's record stream (`mcap.stream_reader.StreamReader`): no salvage of
damaged files here (the rig's own layouts have it, pipeline.formats.mcap_read); a damaged
file is rejected with the reader's reason.
"""
from __future__ import annotations

import io
import json
import re
from typing import Any

import numpy as np

from pipeline.errors import InputFileError
from pipeline.formats.logrun import LogRun
from pipeline.formats.profile import ColumnSpec, Profile
from pipeline.formats.rigmap import Channel, build_logrun, missing_fields_message
from pipeline.schema import NS_PER_S

_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")
_INDEX = re.compile(r"\[(\d+)\]")


def _decoders():
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

    return [Ros2Decoders(), ProtobufDecoders()]


def _decoder(factories, channel, schema, path: str):
    if channel.message_encoding == "json":
        return lambda data: json.loads(data)
    for f in factories:
        fn = f.decoder_for(channel.message_encoding, schema)
        if fn is not None:
            return fn
    raise InputFileError(path, f"topic {channel.topic}: message encoding "
                               f"{channel.message_encoding!r} (schema "
                               f"{schema.name if schema else 'none'!r}) cannot be decoded "
                               "(known: cdr, protobuf, json)")


def _parse_path(spec_field: str, path: str, key: str) -> list[tuple[str, list[int]]]:
    parts = []
    for part in spec_field.split("."):
        m = _PART.match(part)
        if not m:
            raise InputFileError(path, f"{key} {spec_field!r} is not a field path like "
                                       "'position[0]' or 'pose.position.x'")
        parts.append((m.group(1), [int(i) for i in _INDEX.findall(m.group(2))]))
    return parts


def _fields_of(obj) -> list[str]:
    if isinstance(obj, dict):
        return sorted(obj)
    names = getattr(obj, "__slots__", None) or list(getattr(obj, "__dict__", {}))
    if not names and hasattr(obj, "DESCRIPTOR"):
        names = [f.name for f in obj.DESCRIPTOR.fields]
    return sorted(n for n in names if not n.startswith("_"))


def _get(obj, parts, shown: str, path: str, topic: str):
    cur = obj
    for name, indices in parts:
        if isinstance(cur, dict):
            if name not in cur:
                raise KeyError(name)
            cur = cur[name]
        else:
            if not hasattr(cur, name) or name.startswith("_"):
                raise KeyError(name)
            cur = getattr(cur, name)
        for i in indices:
            try:
                cur = cur[i]
            except (IndexError, TypeError, KeyError):
                raise InputFileError(path, f"topic {topic}: field {shown!r}: {name} has no "
                                           f"element [{i}]") from None
    return cur


def _has(obj, parts) -> bool:
    try:
        _get(obj, parts, "", "", "")
    except (KeyError, InputFileError):
        return False
    return True


def _number(value, shown: str, topic: str, k: int, path: str) -> float:
    if isinstance(value, bool):
        return 1.0 if value else 0.0
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    if hasattr(value, "sec") and hasattr(value, "nanosec"):
        return float(value.sec) * NS_PER_S + float(value.nanosec)
    raise InputFileError(path, f"topic {topic}: message {k}: field {shown!r} holds "
                               f"{type(value).__name__} {str(value)[:40]!r}, not a number")


def read_topics_mcap(data: bytes, path: str, profile: Profile) -> LogRun:
    """Read the topics and fields named by `profile` from an MCAP file into a LogRun.

    Raises InputFileError: not MCAP, a topic or field the file does not hold (listing the
    topics with their schemas, or the fields of the topic's first message, and the profile key
    to change), a message that does not decode, a field that is not a number.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel as McapChannel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    msg = missing_fields_message(profile, [], "topics")
    specs = [s for s in profile.columns.values() if s.derive is None and not s.absent]
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    meta: dict[str, str] = {}
    wanted_topics = {s.topic for s in specs}
    raw: dict[str, list[tuple[int, bytes]]] = {t: [] for t in wanted_topics}
    try:
        for record in StreamReader(io.BytesIO(data), skip_magic=False,
                                   emit_chunks=False).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, McapChannel):
                channels[record.id] = record
            elif isinstance(record, Metadata) and record.name == "run":
                meta.update({str(k): str(v) for k, v in record.metadata.items()})
            elif isinstance(record, Message):
                ch = channels.get(record.channel_id)
                if ch is not None and ch.topic in raw:
                    raw[ch.topic].append((record.log_time, record.data))
    except (McapError, ValueError, EOFError, OSError, KeyError, IndexError) as exc:
        raise InputFileError(path, f"is not a readable MCAP file ({type(exc).__name__}: {exc}); "
                                   "profiled MCAP files are read whole, without salvage") from None
    except Exception as exc:  # struct.error and the like from a damaged record
        if type(exc).__module__ not in ("struct", "zstandard", "lz4.frame", "_struct"):
            raise
        raise InputFileError(path, f"is not a readable MCAP file ({exc})") from None
    by_topic = {ch.topic: ch for ch in channels.values()}
    listing = ", ".join(f"{t} ({by_topic[t].message_encoding}, "
                        f"{schemas[by_topic[t].schema_id].name if by_topic[t].schema_id in schemas else 'no schema'})"
                        for t in sorted(by_topic)) or "none"
    if msg:
        raise InputFileError(path, msg.replace("topics: none", f"topics: {listing}"))
    factories = _decoders()
    decoded: dict[str, tuple[np.ndarray, list]] = {}
    for topic in sorted(wanted_topics):
        users = [s for s in specs if s.topic == topic]
        if topic not in by_topic:
            keys = ", ".join(f"columns.{s.rig_field}.topic" for s in users)
            raise InputFileError(path, f"topic {topic!r} ({keys} in the profile) is not in the "
                                       f"file; the topics found: {listing}")
        if not raw[topic]:
            raise InputFileError(path, f"topic {topic!r} holds no messages")
        ch = by_topic[topic]
        fn = _decoder(factories, ch, schemas.get(ch.schema_id), path)
        objs = []
        for k, (_, blob) in enumerate(raw[topic]):
            try:
                objs.append(fn(blob))
            except Exception as exc:  # any decoder failure is this message's problem
                raise InputFileError(path, f"topic {topic}: message {k} does not decode as "
                                           f"{ch.message_encoding} "
                                           f"({type(exc).__name__}: {exc})") from None
        logs = np.fromiter((t for t, _ in raw[topic]), dtype=np.int64, count=len(raw[topic]))
        decoded[topic] = (logs, objs)
    out: dict[str, Channel] = {}
    time_field = profile.time.field if profile.time is not None else None
    notes: list[str] = []
    for s in specs:
        logs, objs = decoded[s.topic]
        field = time_field
        if field is not None and not _has(objs[0], _parse_path(field, path, "time.field")):
            note = (f"topic {s.topic} has no {field!r} (time.field): its log times are used")
            if note not in notes:
                notes.append(note)
            field = None
        out[s.rig_field] = _channel(s, logs, objs, field, path)
    if "valve" in profile.columns and profile.columns["valve"].derive is not None:
        out["valve"] = Channel(profile.columns["valve"], np.zeros(0))
    other = sorted(set(by_topic) - wanted_topics)
    if other:
        notes.append(f"topics not mapped by the profile ignored: {', '.join(other)}")
    return build_logrun(path, profile, meta, out, None, t_absolute=True,
                        fmt=f"profile-{profile.dialect}", notes=notes)


def _channel(s: ColumnSpec, logs: np.ndarray, objs: list, time_field: str | None,
             path: str) -> Channel:
    key = f"columns.{s.rig_field}.field"
    parts = _parse_path(s.field, path, key)
    tparts = _parse_path(time_field, path, "time.field") if time_field else None
    values: list[float] = []
    times: list[int] = []
    for k, obj in enumerate(objs):
        try:
            v = _get(obj, parts, s.field, path, s.topic)
        except KeyError as exc:
            raise InputFileError(path, f"topic {s.topic}: message {k} has no field "
                                       f"{exc.args[0]!r} ({key} {s.field!r} in the profile); "
                                       f"its fields: {', '.join(_fields_of(obj)) or 'none'}") from None
        t = logs[k]
        if tparts is not None:
            try:
                t = _get(obj, tparts, time_field, path, s.topic)
            except KeyError as exc:
                raise InputFileError(path, f"topic {s.topic}: message {k} has no time field "
                                           f"{exc.args[0]!r} (time.field in the profile); its "
                                           f"fields: {', '.join(_fields_of(obj))}") from None
        if isinstance(v, (list, tuple)) or (hasattr(v, "__len__") and not isinstance(v, (str, bytes, dict))):
            vs = list(v)
            ts = list(t) if tparts is not None and hasattr(t, "__len__") else None
            if ts is None or len(ts) != len(vs):
                raise InputFileError(path, f"topic {s.topic}: field {s.field!r} holds "
                                           f"{len(vs)} values per message: name their times "
                                           "with time.field (a list of the same length), or "
                                           f"pick one element with {key}: '{s.field}[0]'")
            values.extend(_number(x, s.field, s.topic, k, path) for x in vs)
            times.extend(int(_number(x, time_field, s.topic, k, path)) for x in ts)
        else:
            values.append(_number(v, s.field, s.topic, k, path))
            times.append(int(t) if tparts is None else int(_number(t, time_field, s.topic, k, path)))
    return Channel(s, np.asarray(values, dtype=np.float64), np.asarray(times, dtype=np.int64))
