"""An independent client of the Foxglove WebSocket protocol, written from
its specification (https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md),
to check the monitor's live server without the Foxglove SDK that serves it.
The SDK (0.30) negotiates the protocol's v1 as `foxglove.sdk.v1`, the
name that replaced `foxglove.websocket.v1`: the same messages, schemas
inline in each channel's advertisement.

    python3 foxglove_client.py URL TOPIC [TOPIC ...] --messages N --timeout S

Subscribes to each advertised channel whose topic is one of TOPIC, decodes
N binary Message Data frames per topic (opcode 0x01: u32 subscription id,
u64 log time in ns, little-endian, then the payload: JSON, as advertised),
tries a client publish (which a read-only server must refuse or ignore),
and prints one JSON object: what was advertised, what was received, and
what the server said.
"""

import argparse
import json
import struct
import sys
import time

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("url")
    parser.add_argument("topics", nargs="+")
    parser.add_argument("--messages", type=int, default=20)
    parser.add_argument("--timeout", type=float, default=20.0)
    args = parser.parse_args()

    result = {"server_info": None, "advertised": {}, "received": {}, "statuses": []}
    wanted = set(args.topics)
    subscriptions = {}  # subscription id -> topic
    next_subscription = 1
    deadline = time.monotonic() + args.timeout
    with connect(args.url, subprotocols=[SUBPROTOCOL], open_timeout=args.timeout) as ws:
        result["subprotocol"] = ws.subprotocol
        while time.monotonic() < deadline:
            done = wanted and all(
                len(result["received"].get(t, [])) >= args.messages for t in wanted
            )
            if done:
                break
            try:
                frame = ws.recv(timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                kind = op.get("op")
                if kind == "serverInfo":
                    result["server_info"] = op
                    # A read-only server advertises no clientPublish: try it
                    # anyway, as a hostile client would.
                    ws.send(json.dumps({
                        "op": "advertise",
                        "channels": [{"id": 1, "topic": "/rtg/62/cmd", "encoding": "json",
                                      "schemaName": "rtg.ActuatorCommand"}],
                    }))
                    ws.send(struct.pack("<BI", 0x01, 1) + b'{"skew_displacement_m": 0.3}')
                elif kind == "advertise":
                    for channel in op["channels"]:
                        result["advertised"][channel["topic"]] = {
                            "encoding": channel["encoding"],
                            "schemaName": channel["schemaName"],
                            "schemaEncoding": channel.get("schemaEncoding"),
                            "schema_has_twist": "twist_angle_rad" in channel.get("schema", ""),
                        }
                        if channel["topic"] in wanted:
                            subscriptions[next_subscription] = channel["topic"]
                            ws.send(json.dumps({
                                "op": "subscribe",
                                "subscriptions": [{"id": next_subscription,
                                                   "channelId": channel["id"]}],
                            }))
                            next_subscription += 1
                elif kind == "status":
                    result["statuses"].append(op.get("message", ""))
            else:
                if frame[0] != MESSAGE_DATA:
                    continue
                subscription, log_time_ns = struct.unpack_from("<IQ", frame, 1)
                topic = subscriptions.get(subscription)
                if topic is None:
                    continue
                message = json.loads(frame[13:])
                received = result["received"].setdefault(topic, [])
                if len(received) < args.messages:
                    received.append({"log_time_ns": log_time_ns, "message": message})
    json.dump(result, sys.stdout)


if __name__ == "__main__":
    main()
