"""A crane's CAN devices written independently of the project, on python
canopen's LocalNode: two CiA 402 drives in cyclic synchronous position
mode, a CiA 406 twist encoder and the hoist's position node, for testing
the gateway (our CANopen master) against a stack we did not write.

LocalNode gives the object dictionary, the SDO server, NMT and the
heartbeat producer. What it does not do is written here from the
standards, not from the project's emulator:
- CiA 301: TPDOs sent on SYNC as their mapping says (0x1800/0x1A00),
  received RPDOs written into the dictionary as theirs says (0x1400/0x1600),
  taking effect at the next SYNC; the remapping procedure (a mapping
  written only while its PDO is invalid and its count is 0); reset node /
  reset communication restoring the defaults, then the boot-up message;
  the consumer heartbeat (0x1016) and the RPDO event timer (0x1400:5)
  faulting the drive (EMCY 0x8130, 0x8250); EMCY 0000 after a fault reset.
- CiA 402: the state machine driven by the controlword (0x6040), reported
  in the statusword (0x6041); in CSP (0x6060 = 8) and Operation enabled,
  the position actual (0x6064) follows the target (0x607A), within the
  software limits (0x607D) where the drive has them.
- CiA 406: the position value (0x6004) in TPDO1: here a synthetic twist.

Personalities (--personality):
- static: the mappings are read-only and are the crane file's (statusword,
  position / controlword, target); no 0x607D.
- minimal: remappable mappings, no RPDO event timer (0x1400:5), no
  consumer heartbeat (0x1016); 0x1017 is 0 (heartbeat off) by default;
  software position limits (0x607D), to which a target is clamped.
Either reboots a node on command (`reboot NODE` on stdin: boot-up,
pre-operational, defaults restored), and `fault NODE`, `silence NODE`,
`restore NODE` do what they say. What a real device does that a tidy one
does not: `--drive-start NODE:COUNTS` powers a drive up reading COUNTS (an
incremental sensor, a lost homing: anywhere, the travel's outside
included; 50000 otherwise); `reboot-lose NODE` reboots a drive that comes
back reading 0, its position lost, as python canopen's LocalNode's
default is; `reboot-shift NODE COUNTS` reboots a position node that comes
back reading COUNTS more (an encoder's preset lost, or the encoder
replaced). Each drive keeps the largest step between two targets it took
while enabled and the targets its limits clamped, for the summary.

Usage: independent_crane.py --port PORT --personality static|minimal
Prints "ready" once every node has sent its boot-up; reads commands from
stdin; prints one JSON line per node on "quit".
"""

import argparse
import json
import math
import struct
import sys
import threading
import time

import canopen
from canopen import objectdictionary as od_

U8, U16, U32 = od_.UNSIGNED8, od_.UNSIGNED16, od_.UNSIGNED32
I8, I32 = od_.INTEGER8, od_.INTEGER32
FORMAT = {U8: "<B", U16: "<H", U32: "<I", I8: "<b", I32: "<i"}

# CiA 402 statusword patterns (mask 0x6F) and controlword commands.
SW = {
    "switch_on_disabled": 0x0040,
    "ready_to_switch_on": 0x0021,
    "switched_on": 0x0023,
    "operation_enabled": 0x0027,
    "fault": 0x0008,
}


def variable(od, index, sub, name, dtype, access, default, record=None):
    v = od_.ODVariable(name, index, sub)
    v.data_type, v.access_type, v.default = dtype, access, default
    if record is None:
        od.add_object(v)
    else:
        record.add_member(v)
    return v


def record(od, index, name, members):
    r = od_.ODRecord(name, index)
    for sub, (mname, dtype, access, default) in members.items():
        variable(od, index, sub, mname, dtype, access, default, record=r)
    od.add_object(r)


def pdo_objects(od, comm, cob, transmission, entries, mapping_access, event_timer):
    comm_members = {
        0: ("highest sub-index", U8, "ro", 5 if event_timer else 2),
        1: ("COB-ID", U32, "rw", cob),
        2: ("transmission type", U8, "rw", transmission),
    }
    if event_timer:
        comm_members[5] = ("event timer", U16, "rw", 0)
    record(od, comm, "communication", comm_members)
    members = {0: ("count", U8, mapping_access, len(entries))}
    for i in range(8):
        members[i + 1] = ("entry %d" % (i + 1), U32, mapping_access, entries[i] if i < len(entries) else 0)
    record(od, comm + 0x200, "mapping", members)


class Device:
    """A node: its LocalNode and what LocalNode leaves to us."""

    def __init__(self, network, node_id, od_builder, gateway_id):
        self.network, self.id, self.gateway_id = network, node_id, gateway_id
        self.od_builder = od_builder
        self.silent = False
        self.lock = threading.RLock()
        self.node = canopen.LocalNode(node_id, od_builder())
        self.node.add_write_callback(self.on_write)
        network.add_node(self.node)
        network.subscribe(0x080, self.on_sync_frame)
        network.subscribe(0x000, self.on_nmt)
        self.pending = {}
        self.syncs = 0
        self.tpdos_sent = 0

    # Values in the dictionary, by the OD's own types.
    def get(self, index, sub=0):
        obj = self.node._find_object(index, sub)
        return struct.unpack(FORMAT[obj.data_type], self.node.get_data(index, sub))[0]

    def put(self, index, sub, value):
        obj = self.node._find_object(index, sub)
        self.node.data_store.setdefault(index, {})[sub] = struct.pack(FORMAT[obj.data_type], value)

    def has(self, index, sub=0):
        try:
            self.node._find_object(index, sub)
            return True
        except canopen.SdoAbortedError:
            return False

    def on_write(self, index, subindex, od, data, **kwargs):
        # CiA 301's remapping procedure: a mapping entry or count is written
        # only while the PDO is invalid (COB-ID bit 31) and, for the
        # entries, while the count is 0.
        if index in (0x1600, 0x1A00):
            comm = index - 0x200
            if not self.get(comm, 1) & 0x80000000:
                raise canopen.SdoAbortedError(0x06010000)
            if subindex > 0 and self.get(index, 0) != 0:
                raise canopen.SdoAbortedError(0x06010000)

    def send(self, cob, data):
        if not self.silent:
            self.network.send_message(cob, bytes(data))

    def operational(self):
        return self.node.nmt.state == "OPERATIONAL"

    def on_nmt(self, cob, data, ts):
        command, node = data[0], data[1]
        if node not in (0, self.id):
            return
        if command in (0x81, 0x82):
            self.reboot()

    def reboot(self):
        """CiA 301: a reset restores the defaults, then the boot-up message
        and pre-operational."""
        with self.lock:
            self.node.nmt.stop_heartbeat()
            self.node.data_store.clear()
            self.reset_application()
            self.node.nmt._state = 0
            if not self.silent:
                self.node.nmt.send_command(0x81)  # INITIALISING: the boot-up
            self.node.nmt._state = 127

    def reset_application(self):
        pass

    def mapping(self, comm):
        entries = []
        for sub in range(1, self.get(comm + 0x200, 0) + 1):
            entry = self.get(comm + 0x200, sub)
            entries.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
        return entries

    def on_sync_frame(self, cob, data, ts):
        with self.lock:
            self.syncs += 1
            if not self.operational():
                return
            self.on_sync()
            cob_id = self.get(0x1800, 1)
            if cob_id & 0x80000000 or self.get(0x1800, 2) != 1:
                return
            payload = b""
            for index, sub, bits in self.mapping(0x1800):
                value = self.get(index, sub)
                payload += int(value & ((1 << bits) - 1)).to_bytes(bits // 8, "little")
            self.send(cob_id & 0x7FF, payload)
            self.tpdos_sent += 1

    def on_sync(self):
        pass


class Drive(Device):
    def __init__(self, network, node_id, personality, gateway_id, position):
        self.personality = personality
        self.initial_position = position
        self.static = personality == "static"
        super().__init__(network, node_id, self.dictionary, gateway_id)
        network.subscribe(0x200 + node_id, self.on_rpdo)
        network.subscribe(0x700 + gateway_id, self.on_gateway_heartbeat)
        self.reset_application()
        self.last_gateway_heartbeat = None
        self.last_rpdo = None
        self.largest_step = 0
        self.clamped = 0
        self.last_target = None

    def dictionary(self):
        od = od_.ObjectDictionary()
        static = self.personality == "static"
        variable(od, 0x1000, 0, "device type", U32, "ro", 0x00020192)
        variable(od, 0x1001, 0, "error register", U8, "ro", 0)
        variable(od, 0x1017, 0, "producer heartbeat", U16, "rw", 0)
        if static:
            record(od, 0x1016, "consumer heartbeat", {
                0: ("count", U8, "ro", 1), 1: ("consumer 1", U32, "rw", 0)})
        mapping_access = "ro" if static else "rw"
        pdo_objects(od, 0x1400, 0x200 + self.id, 0xFF, [0x60400010, 0x607A0020],
                    mapping_access, event_timer=static)
        pdo_objects(od, 0x1800, 0x180 + self.id, 0xFF, [0x60410010, 0x60640020],
                    mapping_access, event_timer=False)
        if not static:
            record(od, 0x607D, "software position limit", {
                0: ("count", U8, "ro", 2),
                1: ("min position limit", I32, "rw", -(1 << 31)),
                2: ("max position limit", I32, "rw", (1 << 31) - 1)})
        variable(od, 0x6040, 0, "controlword", U16, "rw", 0)
        variable(od, 0x6041, 0, "statusword", U16, "ro", SW["switch_on_disabled"])
        variable(od, 0x6060, 0, "modes of operation", I8, "rw", 0)
        variable(od, 0x6061, 0, "modes of operation display", I8, "ro", 0)
        variable(od, 0x6064, 0, "position actual", I32, "ro", 0)
        variable(od, 0x607A, 0, "target position", I32, "rw", 0)
        return od

    def reset_application(self):
        # The CiA 402 state is application data: a power glitch restarts it
        # too, in Switch on disabled; the trolley stays where it is.
        self.last_target = None
        self.state = "switch_on_disabled"
        position = getattr(self, "position", self.initial_position)
        self.position = position
        self.controlword = 0
        self.put(0x6064, 0, int(position))
        self.update_statusword()

    def update_statusword(self):
        sw = SW[self.state] | 0x0200
        if self.state in ("switched_on", "operation_enabled"):
            sw |= 0x0010
        if self.state == "operation_enabled" and self.get(0x6060) == 8:
            sw |= 0x1000
        self.put(0x6041, 0, sw)

    def on_write(self, index, subindex, od, data, **kwargs):
        super().on_write(index, subindex, od, data)
        if index == 0x6040:
            self.apply_controlword(struct.unpack("<H", data)[0])
        if index == 0x6060:
            self.put(0x6061, 0, struct.unpack("<b", data)[0])

    def apply_controlword(self, cw):
        """CiA 402 figure 4's transitions."""
        rising_reset = cw & 0x80 and not self.controlword & 0x80
        self.controlword = cw
        s = self.state
        if s == "fault":
            if rising_reset:
                self.state = "switch_on_disabled"
                self.emcy(0x0000, 0)
        elif cw & 0x02 == 0:  # disable voltage
            self.state = "switch_on_disabled"
        elif cw & 0x87 == 0x06:  # shutdown
            if s in ("switch_on_disabled", "switched_on", "operation_enabled"):
                self.state = "ready_to_switch_on"
        elif cw & 0x8F == 0x07:  # switch on / disable operation
            if s in ("ready_to_switch_on", "operation_enabled"):
                self.state = "switched_on"
        elif cw & 0x8F == 0x0F:  # enable operation
            if s == "switched_on":
                self.state = "operation_enabled"
            elif s == "ready_to_switch_on":
                self.state = "operation_enabled"
        self.update_statusword()

    def emcy(self, code, register):
        self.put(0x1001, 0, register)
        if not self.silent:
            self.node.emcy.send(code, register)

    def fault(self, code):
        if self.state != "fault":
            self.state = "fault"
            self.update_statusword()
            self.emcy(code, 0x01)

    def on_rpdo(self, cob, data, ts):
        with self.lock:
            if not self.operational():
                return
            cob_id = self.get(0x1400, 1)
            if cob_id & 0x80000000:
                return
            offset = 0
            for index, sub, bits in self.mapping(0x1400):
                raw = int.from_bytes(data[offset // 8:(offset + bits) // 8], "little")
                offset += bits
                self.pending[index] = raw
            self.last_rpdo = time.monotonic()

    def on_gateway_heartbeat(self, cob, data, ts):
        self.last_gateway_heartbeat = time.monotonic()

    def on_sync(self):
        pending, self.pending = self.pending, {}
        if 0x6040 in pending:
            self.apply_controlword(pending[0x6040])
        if 0x607A in pending:
            target = pending[0x607A]
            target = target - (1 << 32) if target & 0x80000000 else target
            self.put(0x607A, 0, target)
        if self.state == "operation_enabled" and self.get(0x6060) == 8:
            target = self.get(0x607A)
            # The first target after an enable is measured from where the
            # drive stood.
            previous = self.position if self.last_target is None else self.last_target
            self.largest_step = max(self.largest_step, abs(target - previous))
            self.last_target = target
            if self.has(0x607D, 1):
                limited = max(self.get(0x607D, 1), min(self.get(0x607D, 2), target))
                if limited != target:
                    self.clamped += 1
                target = limited
            self.position = target
            self.put(0x6064, 0, int(self.position))

    def watch(self, now):
        """The drive's own watchdogs (CiA 301): consumer heartbeat, RPDO
        event timer; each faults an enabled drive."""
        with self.lock:
            if not self.operational() or self.state != "operation_enabled":
                return
            if self.has(0x1016, 1):
                consumer = self.get(0x1016, 1)
                ms = consumer & 0xFFFF
                if ms and consumer >> 16 == self.gateway_id and self.last_gateway_heartbeat:
                    if now - self.last_gateway_heartbeat > ms / 1000.0:
                        self.fault(0x8130)
            if self.has(0x1400, 5):
                ms = self.get(0x1400, 5)
                if ms and self.last_rpdo and now - self.last_rpdo > ms / 1000.0:
                    self.fault(0x8250)


class PositionNode(Device):
    """CiA 406: the position value (0x6004) in TPDO1; `value(t)` gives it."""

    def __init__(self, network, node_id, gateway_id, value):
        self.value = value
        self.shift = 0
        super().__init__(network, node_id, self.dictionary, gateway_id)
        self.t0 = time.monotonic()

    def dictionary(self):
        od = od_.ObjectDictionary()
        variable(od, 0x1000, 0, "device type", U32, "ro", 0x00010196)
        variable(od, 0x1017, 0, "producer heartbeat", U16, "rw", 0)
        pdo_objects(od, 0x1800, 0x180 + self.id, 1, [0x60040020], "rw", event_timer=False)
        variable(od, 0x6004, 0, "position value", U32, "ro", 0)
        return od

    def on_sync(self):
        value = int(self.value(time.monotonic() - self.t0)) + self.shift
        self.put(0x6004, 0, value & 0xFFFFFFFF)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--personality", choices=["static", "minimal"], required=True)
    p.add_argument("--drive-start", action="append", default=[], metavar="NODE:COUNTS")
    p.add_argument("--twist-deg", type=float, default=2.0,
                   help="the synthetic twist's initial amplitude (0: a container at rest)")
    args = p.parse_args()
    start = {int(n): int(c) for n, c in (s.split(":") for s in args.drive_start)}
    network = canopen.Network()
    network.connect(interface="socketcand", host="127.0.0.1", port=args.port, channel="can0")
    gateway = 1
    drives = [Drive(network, n, args.personality, gateway, start.get(n, 50000)) for n in (2, 3)]
    # A twist of 2 degrees (--twist-deg) decaying, about the encoder's
    # mid-range zero (full-size.toml: 65536 counts per turn, zero at 32768,
    # inverted).
    amplitude = args.twist_deg
    encoder = PositionNode(network, 5, gateway, lambda t: 32768 - 65536 / 360.0 * amplitude * math.exp(-t / 20.0) * math.cos(2 * math.pi * t / 8.0))
    hoist = PositionNode(network, 6, gateway, lambda t: 20000)  # 20 m of rope
    nodes = {d.id: d for d in drives + [encoder, hoist]}
    for n in nodes.values():
        n.reboot()
    print("ready", flush=True)
    stop = threading.Event()

    def watchdogs():
        while not stop.is_set():
            now = time.monotonic()
            for d in drives:
                d.watch(now)
            time.sleep(0.005)

    threading.Thread(target=watchdogs, daemon=True).start()
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        if words[0] == "quit":
            break
        verb, node = words[0], nodes[int(words[1])]
        with node.lock:
            if verb == "fault":
                node.fault(0x5000)
            elif verb == "silence":
                node.silent = True
            elif verb == "restore":
                node.silent = False
            elif verb == "reboot":
                node.reboot()
            elif verb == "reboot-lose":
                node.position = 0
                node.reboot()
            elif verb == "reboot-shift":
                node.shift += int(words[2])
                node.reboot()
        print("done %s" % line.strip(), flush=True)
    stop.set()
    for n in nodes.values():
        n.node.nmt.stop_heartbeat()
    for n in nodes.values():
        summary = {"node": n.id, "nmt": n.node.nmt.state, "syncs": n.syncs, "tpdos": n.tpdos_sent}
        if isinstance(n, Drive):
            summary.update(state=n.state, position=n.position,
                           largest_step=n.largest_step, clamped=n.clamped)
        print(json.dumps(summary), flush=True)
    network.disconnect()


if __name__ == "__main__":
    main()
