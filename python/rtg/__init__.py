"""The RTG anti-twist loop from Python.

- ``rtg.decode(payload) -> (kind, fields)`` and ``rtg.encode(kind, fields)``:
  the services' own wire codec (the Rust crate ``protocol``, through PyO3),
  for every message; ``rtg.key(crane, topic)`` and ``rtg.alive_key``.
- ``rtg.controller_design(path)``: a law's design from a file's
  ``[controller]`` section, by rtg-controller's rules.
- ``rtg.read_record(path)``: a run record's header and entries;
  ``rtg.read_candump(path)``: a candump log's frames, by the project's
  reader; ``rtg.frames`` loads records, MCAP recordings and candump
  logs into numpy and pandas.
- ``rtg.loop.serve(law)``: a law written in Python in the loop, over
  Zenoh, as rtg-controller runs one (``examples/lqr.py``).
"""

from ._rtg import (  # noqa: F401
    BUILD_PROFILE,
    KINDS,
    WIRE_VERSION,
    RecordFile,
    alive_key,
    controller_design,
    decode,
    decode_state,
    encode,
    encode_command,
    key,
    read_candump,
    read_record,
    unix_now_ns,
)
