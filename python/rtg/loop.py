"""A law written in Python, in a crane's loop, as rtg-controller runs one.

``serve(make_law)`` is a controller service: ``make_law(design)`` builds a
law from the file's ``[controller]`` design (``rtg.controller_design``),
and the law's ``update(x)`` maps one checked sample (``LawInput``) to the
skew displacement to command, metres. What it keeps of rtg-controller
(controller/src/service.rs and crane.rs), so that a plant edge cannot tell
the two apart:

- the same flags (``--config``, ``--crane``, ``--law``, ``--listen``,
  ``--connect``, ``--zenoh-config``, ``--mode``, ``--record-dir``,
  ``--until-plants-leave``) and the same Zenoh default without a file:
  a peer, no multicast scouting, no gossip, only the endpoints given;
- the liveliness token ``rtg/<crane>/alive/controller``, declared once the
  law is built (a lockstep plant starts on it);
- samples checked before the law sees them: another crane's, out of
  order, not newer in time, or with a value that is not finite or not
  physically possible (the Rust bounds) are refused and counted;
- dt measured between samples, the nominal period for the first sample
  and after a gap of more than 100 periods;
- the first command only once the plant's command subscriber is known
  (Zenoh drops a put that no subscriber matches at the source);
- the commands' QoS of ``net::Flow::Loop``: RealTime priority, express,
  congestion control Drop;
- every command recorded with ``--record-dir`` (DIR/crane-<id>.rtgrun);
- at exit, one JSON line per crane with CraneSummary's fields.

Not kept: the controller's telemetry (a Python law's internals are its
own), the resync after a plant restarts its sequence (a restarted plant
needs a restarted Python controller), and the systemd watchdog.

The law runs on a thread of its own per crane, fed by a one-slot ring
(the newest sample wins, as rtg-controller's LatestSlot), never on Zenoh's
receive thread: an exception in the law ends that crane's thread, the
service exits non-zero naming it, and so does a law that has not returned
for a second (stalled); the plant edge's watchdog stops the trolleys, as
for any controller that stops answering.
"""

import argparse
import json
import math
import os
import sys
import threading
import time
from typing import Callable, NamedTuple, Protocol

import zenoh

import rtg

#: The Rust controller's bounds on a sample's values (controller/src/crane.rs).
MAX_TWIST_RAD = math.pi / 2
MAX_TWIST_RATE_RAD_S = 10.0
MAX_SKEW_M = 10.0
MAX_ROPE_M = 200.0
#: A gap of more than this many periods is a new stream, not a dt.
MAX_DT_PERIODS = 100
#: StatusBits the plant edge sets when it did not do what was commanded.
SAFE_STOP, TRAVEL_CLAMPED, RATE_LIMITED = 1 << 3, 1 << 4, 1 << 5
#: How long a plant must have been silent before --until-plants-leave asks.
PLANT_SILENT_S = 1.0
#: A law that has not returned for this long is stalled: the service
#: stops, naming it (rtg-controller's LOOP_STALL).
LAW_STALL_S = 1.0


class LawInput(NamedTuple):
    """One checked sample, as controller::LawInput."""

    dt_s: float
    twist_angle_rad: float
    twist_rate_rad_s: float
    rope_length_m: float
    command_overridden: bool


class Law(Protocol):
    def update(self, x: LawInput) -> float: ...


def saturate(u_raw_m: float, limit_m: float) -> float:
    """controller::laws::saturate: f64::clamp, in its order."""
    if u_raw_m < -limit_m:
        return -limit_m
    if u_raw_m > limit_m:
        return limit_m
    return u_raw_m


def zenoh_config(args) -> "zenoh.Config":
    """The services' Zenoh configuration from the same flags (net::ZenohArgs)."""
    if args.zenoh_config:
        config = zenoh.Config.from_file(args.zenoh_config)
    else:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("scouting/gossip/enabled", "false")
        config.insert_json5("listen/endpoints", "[]")
    if args.mode:
        config.insert_json5("mode", json.dumps(args.mode))
    if args.connect:
        config.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.listen:
        config.insert_json5("listen/endpoints", json.dumps(args.listen))
    return config


def parse_args(argv=None):
    p = argparse.ArgumentParser(description="a Python law as the crane's controller")
    p.add_argument("--config", required=True, help="a file with the [controller] section")
    p.add_argument("--crane", type=int, action="append", default=[], help="a crane to serve (repeatable)")
    p.add_argument("--law", help="the law's name, as given to rtg-controller (recorded)")
    p.add_argument("--telemetry-every", type=int, default=10, help="accepted; no telemetry is published")
    p.add_argument("--record-dir", help="record every command into DIR/crane-<id>.rtgrun")
    p.add_argument("--until-plants-leave", action="store_true")
    p.add_argument("--spin-us", type=int, default=0, help="accepted; a Python law never spins")
    p.add_argument("--law-on-receive", action="store_true", help="accepted; a Python law runs on its own thread")
    p.add_argument("--zenoh-config")
    p.add_argument("--mode")
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--listen", action="append", default=[])
    return p.parse_args(argv)


class Crane:
    """One crane's loop: its checks, its law, its publisher and its account."""

    def __init__(self, session, crane: int, law: Law, design: dict, record_dir):
        self.crane = crane
        self.law = law
        self.nominal_period_ns = round(design["nominal_period_s"] * 1e9)
        self.last = None  # (seq, sample_time_ns)
        self.next_seq = 0
        self.used = self.sent = self.malformed = self.rejected = self.mismatches = 0
        self.residence_ns = []
        self.last_sample_monotonic = None
        self.error = None
        self.in_law_since = None  # monotonic, while the law runs
        self.record = None
        if record_dir:
            os.makedirs(record_dir, exist_ok=True)
            self.record = rtg.RecordFile(
                os.path.join(record_dir, f"crane-{crane}.rtgrun"),
                "rtg python loop",
                f"crane {crane}, law {design['law']} in Python",
            )
        self.publisher = session.declare_publisher(
            rtg.key(crane, "cmd"),
            priority=zenoh.Priority.REAL_TIME,
            express=True,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self.subscriber = session.declare_subscriber(rtg.key(crane, "state"), zenoh.handlers.RingChannel(1))
        self.token = session.liveliness().declare_token(rtg.alive_key(crane, "controller"))
        self.thread = threading.Thread(target=self._run, name=f"crane-{crane}", daemon=True)

    def _check(self, s):
        """The sample as LawInput, or None (refused and counted)."""
        crane_id, seq, t_ns, angle, rate, rope, skew1, skew2, status = s
        if crane_id != self.crane:
            return None
        for value, bound in (
            (angle, MAX_TWIST_RAD),
            (rate, MAX_TWIST_RATE_RAD_S),
            (skew1, MAX_SKEW_M),
            (skew2, MAX_SKEW_M),
        ):
            if not (math.isfinite(value) and abs(value) <= bound):
                return None
        if not (math.isfinite(rope) and 0.0 < rope <= MAX_ROPE_M):
            return None
        if self.last is not None and (seq <= self.last[0] or t_ns <= self.last[1]):
            return None
        if self.last is None or t_ns - self.last[1] > MAX_DT_PERIODS * self.nominal_period_ns:
            dt_ns = self.nominal_period_ns
        else:
            dt_ns = t_ns - self.last[1]
        if abs(dt_ns - self.nominal_period_ns) * 100 > self.nominal_period_ns:
            self.mismatches += 1
        self.last = (seq, t_ns)
        overridden = bool(status & (RATE_LIMITED | TRAVEL_CLAMPED | SAFE_STOP))
        return LawInput(dt_ns * 1e-9, angle, rate, rope, overridden)

    def _wait_for_subscriber(self, timeout_s=5.0):
        deadline = time.monotonic() + timeout_s
        while not self.publisher.matching_status:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"crane {self.crane}: the plant sends samples but no subscriber to its "
                    f"commands reached this session in {timeout_s} s (through a router: its "
                    "access control, see its audit trail)"
                )
            time.sleep(0.0005)

    def _run(self):
        try:
            ready = False
            while True:
                try:
                    sample = self.subscriber.handler.recv()
                except Exception:
                    return  # the subscriber was undeclared: the service stops
                received = time.perf_counter_ns()
                received_unix_ns = rtg.unix_now_ns()
                self.last_sample_monotonic = time.monotonic()
                try:
                    s = rtg.decode_state(bytes(sample.payload))
                except ValueError:
                    self.malformed += 1
                    continue
                x = self._check(s)
                if x is None:
                    self.rejected += 1
                    continue
                if not ready:
                    self._wait_for_subscriber()
                    ready = True
                self.in_law_since = time.monotonic()
                u = float(self.law.update(x))
                self.in_law_since = None
                if not math.isfinite(u):
                    raise ValueError(f"crane {self.crane}: the law returned {u} for sample {s[1]}")
                payload = rtg.encode_command(self.crane, self.next_seq, s[1], received_unix_ns, rtg.unix_now_ns(), u)
                self.publisher.put(payload)
                self.residence_ns.append(time.perf_counter_ns() - received)
                self.next_seq += 1
                self.used += 1
                self.sent += 1
                if self.record is not None:
                    self.record.append(rtg.unix_now_ns(), payload)
        except BaseException as e:  # noqa: BLE001 - reported by serve()
            self.error = e

    def summary(self) -> dict:
        """rtg-controller's CraneSummary."""
        r = sorted(self.residence_ns)

        def q(p):
            return r[min(len(r) - 1, int(p * len(r)))] if r else 0

        return {
            "crane_id": self.crane,
            "samples_used": self.used,
            "commands_sent": self.sent,
            "samples_malformed": self.malformed,
            "samples_rejected": self.rejected,
            "samples_overwritten": 0,
            "period_mismatches": self.mismatches,
            "residence": {
                "min_ns": r[0] if r else 0,
                "p50_ns": q(0.5),
                "p99_ns": q(0.99),
                "p999_ns": q(0.999),
                "max_ns": r[-1] if r else 0,
            },
        }


def plants_gone(session, cranes) -> bool:
    """Every plant served and silent, and its liveliness token gone."""
    now = time.monotonic()
    for c in cranes:
        if c.used == 0 or c.last_sample_monotonic is None or now - c.last_sample_monotonic < PLANT_SILENT_S:
            return False
    for c in cranes:
        replies = session.liveliness().get(rtg.alive_key(c.crane, "plant"), timeout=0.3)
        if any(True for _ in replies):
            return False
    return True


def serve(make_law: Callable[[dict], Law], argv=None) -> int:
    """Runs the service until SIGINT or, with --until-plants-leave, until the
    plants are gone; prints the summaries; returns the exit status."""
    args = parse_args(argv)
    design = rtg.controller_design(args.config, args.law)
    cranes_ids = args.crane or design["cranes"]
    if not cranes_ids:
        print("no crane to serve: give --crane or the config's `cranes`", file=sys.stderr)
        return 2
    session = zenoh.open(zenoh_config(args))
    cranes = [Crane(session, c, make_law(design), design, args.record_dir) for c in cranes_ids]
    for c in cranes:
        c.thread.start()
    failed = None
    try:
        while failed is None:
            time.sleep(0.05)
            for c in cranes:
                since = c.in_law_since
                if c.error is None and since is not None and time.monotonic() - since > LAW_STALL_S:
                    c.error = TimeoutError(f"the law has not returned for {LAW_STALL_S} s: stalled")
            failed = next((c for c in cranes if c.error is not None), None)
            if args.until_plants_leave and plants_gone(session, cranes):
                break
    except KeyboardInterrupt:
        pass
    for c in cranes:
        c.subscriber.undeclare()
        c.token.undeclare()
    for c in cranes:
        c.thread.join(timeout=2)
        if c.record is not None:
            c.record.finish()
    session.close()
    for c in cranes:
        print(json.dumps(c.summary()), flush=True)
        if hasattr(c.law, "report"):
            print(f"crane {c.crane}: {c.law.report()}", file=sys.stderr)
    if failed is not None:
        print(f"crane {failed.crane}: the law failed: {failed.error!r}", file=sys.stderr)
        return 1
    return 0
