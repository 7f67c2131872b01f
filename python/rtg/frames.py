"""Run records into numpy and pandas, in one call.

``record_frames(path)`` reads a run record (any service's ``.rtgrun``) and
returns one DataFrame per message kind present (``"state"``, ``"cmd"``,
``"telemetry"``, ...): a row per message, a column per field (nested
fields joined with dots: ``residence.p50_ns``; arrays as lists), and
``time_s``, the record's receive time in seconds on the record's own
clock (``header["clock"]``: the wall clock since its start, or the
simulated clock). ``record_arrays(path, kind)`` gives one kind's numeric
columns as numpy arrays.

``mcap_frames(path)`` reads an MCAP recording of rtg-monitor's (JSON
messages, read with PyPI's mcap): a DataFrame per topic, ``time_s`` from
each message's log time since the first. ``candump_frame(path)`` reads a
candump log (the project's own parser): a row per frame, ``time_s``,
``interface``, ``id``, the flags, ``dlc`` and ``data`` (bytes), with
``d0`` .. ``d7`` as integers (NaN past the frame's length).
"""

import numpy as np
import pandas as pd

import rtg


def record_frames(path) -> "dict[str, pd.DataFrame]":
    header, entries = rtg.read_record(str(path))
    start = header["started_unix_ns"] if header["clock"] == "UnixWall" else 0
    by_kind: "dict[str, list]" = {}
    times: "dict[str, list]" = {}
    for time_ns, kind, fields in entries:
        by_kind.setdefault(kind, []).append(fields)
        times.setdefault(kind, []).append((time_ns - start) * 1e-9)
    frames = {}
    for kind, rows in by_kind.items():
        frame = pd.json_normalize(rows)
        frame.insert(0, "time_s", np.asarray(times[kind]))
        frames[kind] = frame
    return frames


def record_arrays(path, kind: str) -> "dict[str, np.ndarray]":
    frames = record_frames(path)
    if kind not in frames:
        raise KeyError(f"{path}: no {kind} message in the record (it has: {', '.join(sorted(frames)) or 'none'})")
    frame = frames[kind]
    return {c: frame[c].to_numpy() for c in frame.columns if pd.api.types.is_numeric_dtype(frame[c])}


def mcap_frames(path) -> "dict[str, pd.DataFrame]":
    import json

    from mcap.reader import make_reader

    rows: "dict[str, list]" = {}
    times: "dict[str, list]" = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            rows.setdefault(channel.topic, []).append(json.loads(message.data))
            times.setdefault(channel.topic, []).append(message.log_time)
    first = min((t[0] for t in times.values()), default=0)
    frames = {}
    for topic, r in rows.items():
        frame = pd.json_normalize(r)
        frame.insert(0, "time_s", (np.asarray(times[topic], dtype=np.int64) - first) * 1e-9)
        frames[topic] = frame
    return frames


def candump_frame(path) -> pd.DataFrame:
    rows = rtg.read_candump(str(path))
    frame = pd.DataFrame(rows, columns=["time_ns", "interface", "id", "extended", "remote", "error", "data"])
    first = int(frame["time_ns"].iloc[0]) if len(frame) else 0
    frame.insert(0, "time_s", (frame["time_ns"].to_numpy(dtype=np.int64) - first) * 1e-9)
    frame["dlc"] = frame["data"].map(len)
    for i in range(8):
        frame[f"d{i}"] = frame["data"].map(lambda d, i=i: d[i] if i < len(d) else np.nan)
    return frame
