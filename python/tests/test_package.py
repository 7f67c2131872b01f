"""The rtg package against the wire's golden vectors and its own records."""

import math
import re
from pathlib import Path

import pytest

import rtg
from rtg.frames import candump_frame, mcap_frames, record_arrays, record_frames

ROOT = Path(__file__).resolve().parents[2]


def golden_vectors():
    """Every golden vector of protocol/tests/golden.rs (a hex string constant)."""
    text = (ROOT / "protocol/tests/golden.rs").read_text()
    found = re.findall(r'const (\w+): &str =\s*"([0-9a-f]+)";', text)
    assert len(found) >= 10, found
    return found


@pytest.mark.parametrize("name,hexed", golden_vectors())
def test_every_golden_vector_decodes_and_reencodes_to_its_bytes(name, hexed):
    payload = bytes.fromhex(hexed)
    kind, fields = rtg.decode(payload)
    assert kind in rtg.KINDS
    assert rtg.encode(kind, fields) == payload, name


def test_bad_payloads_raise_naming_why():
    state_hex = dict(golden_vectors())["STATE"]
    payload = bytes.fromhex(state_hex)
    with pytest.raises(ValueError, match="trailing"):
        rtg.decode(payload + b"\0")
    with pytest.raises(ValueError, match="wire version"):
        rtg.decode(bytes([rtg.WIRE_VERSION + 1]) + payload[1:])
    with pytest.raises(ValueError, match="shorter"):
        rtg.decode(b"\x05")
    kind, fields = rtg.decode(payload)
    del fields["rope_length_m"]
    with pytest.raises(ValueError, match="rope_length_m"):
        rtg.encode(kind, fields)
    with pytest.raises(ValueError, match="unknown message kind"):
        rtg.encode("twist", {})


def test_the_hot_path_codec_agrees_with_the_general_one():
    payload = rtg.encode_command(7, 1, 2, 3, 4, -0.125)
    assert rtg.decode(payload) == (
        "cmd",
        {
            "crane_id": 7,
            "seq": 1,
            "answers_state_seq": 2,
            "state_receive_unix_ns": 3,
            "publish_unix_ns": 4,
            "skew_displacement_m": -0.125,
            "mode": "Track",
        },
    )
    state = bytes.fromhex(dict(golden_vectors())["STATE"])
    _, fields = rtg.decode(state)
    t = rtg.decode_state(state)
    assert t[:3] == (fields["crane_id"], fields["seq"], fields["sample_time_ns"])
    assert t[3] == fields["twist_angle_rad"] and t[5] == fields["rope_length_m"]


def test_keys_are_the_services_keys():
    assert rtg.key(7, "state") == "rtg/7/state"
    assert rtg.key(7, "cmd") == "rtg/7/cmd"
    assert rtg.alive_key(7, "controller") == "rtg/7/alive/controller"


def test_the_design_is_rtg_controllers():
    d = rtg.controller_design(str(ROOT / "scenarios/paper-digital.toml"), "lqr")
    # eq. 21 with the paper's 40 t container: B l = M g a / (2 J_z).
    j = 40000.0 * (12.0**2 + 2.438**2) / 12.0
    assert d["b_times_l"] == 40000.0 * 9.81 * 12.0 / (2.0 * j)
    assert d["skew_limit_m"] == 0.4 and d["law"] == "lqr"
    with pytest.raises(ValueError, match="law wobble"):
        rtg.controller_design(str(ROOT / "scenarios/paper-digital.toml"), "wobble")


def test_a_record_written_and_loaded_into_pandas(tmp_path):
    path = tmp_path / "run.rtgrun"
    record = rtg.RecordFile(str(path), "pytest", "a test record")
    for i in range(100):
        record.append(1_000_000 * i, rtg.encode_command(3, i, i, 0, 0, 0.001 * i))
    record.finish()
    frames = record_frames(path)
    assert list(frames) == ["cmd"]
    cmd = frames["cmd"]
    assert len(cmd) == 100 and "skew_displacement_m" in cmd.columns
    assert cmd["seq"].tolist() == list(range(100))
    arrays = record_arrays(path, "cmd")
    assert math.isclose(arrays["skew_displacement_m"][-1], 0.099)
    with pytest.raises(KeyError, match="no state message"):
        record_arrays(path, "state")


def test_a_candump_log_into_pandas(tmp_path):
    log = tmp_path / "can.log"
    log.write_text(
        "(1700000000.000100) vcan0 701#05\n"
        "(1700000000.010100) vcan0 181#3712A0860100\n"
        "(1700000000.020100) vcan0 080#\n"
    )
    frame = candump_frame(log)
    assert frame["id"].tolist() == [0x701, 0x181, 0x080]
    assert frame["dlc"].tolist() == [1, 6, 0]
    assert frame["d0"].iloc[1] == 0x37
    assert math.isclose(frame["time_s"].iloc[2], 0.02, abs_tol=1e-9)
    bad = tmp_path / "bad.log"
    bad.write_text("(1700000000.000100) vcan0 701#05\nnot a frame\n")
    with pytest.raises(ValueError, match="bad.log:2"):
        candump_frame(bad)


def test_an_mcap_recording_into_pandas(tmp_path):
    """Written with PyPI's mcap writer as rtg-monitor writes (JSON, a
    JSON schema per channel); the reading through rtg.frames."""
    import json

    from mcap.writer import Writer

    path = tmp_path / "rec.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("StateSample", "jsonschema", b"{}")
        channel = w.register_channel("rtg/1/state", "json", schema)
        for i in range(10):
            body = {"seq": i, "twist_angle_rad": 0.01 * i, "status": 0}
            w.add_message(channel, log_time=1_000_000_000 + 10_000_000 * i, data=json.dumps(body).encode(), publish_time=0)
        w.finish()
    frames = mcap_frames(path)
    state = frames["rtg/1/state"]
    assert state["seq"].tolist() == list(range(10))
    assert math.isclose(state["time_s"].iloc[-1], 0.09)
