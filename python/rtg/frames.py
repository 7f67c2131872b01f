"""Run records into numpy and pandas, in one call.

``record_frames(path)`` reads a run record (any service's ``.rtgrun``) and
returns one DataFrame per message kind present (``"state"``, ``"cmd"``,
``"telemetry"``, ...): a row per message, a column per field (nested
fields joined with dots: ``residence.p50_ns``; arrays as lists), and
``time_s``, the record's receive time in seconds on the record's own
clock (``header["clock"]``: the wall clock since its start, or the
simulated clock). ``record_arrays(path, kind)`` gives one kind's numeric
columns as numpy arrays.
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
