// The Foxglove WebSocket protocol's reference client (@foxglove/ws-protocol's
// FoxgloveClient, the one Lichtblick embeds), written apart from this project
// and from the Foxglove SDK that serves the monitor, pointed at
// `rtg-monitor foxglove`:
//
//     node foxglove_reference_client.mjs URL TOPIC [TOPIC ...]
//         [--subprotocol NAME] [--messages N] [--timeout S] [--advertised T ...]
//
// Offers NAME as its subprotocol (by default the client's own,
// FoxgloveClient.SUPPORTED_SUBPROTOCOL, foxglove.websocket.v1, as Lichtblick
// does), subscribes to each advertised channel whose topic is a TOPIC,
// checks N messages per topic against the JSON schema the server advertised
// for it (ajv), tries to advertise a client channel and publish on it (a
// read-only server must refuse), waits for each --advertised topic to be
// advertised too, and prints one JSON object: the subprotocol the server
// chose, its serverInfo, every channel it advertised with its schema, what
// was received, the schema errors and the statuses it sent. Exits non-zero
// on a timeout.

import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: no named exports
import Ajv2020Module from "ajv/dist/2020.js";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const Ajv2020 = Ajv2020Module.default ?? Ajv2020Module;

function parseArgs(argv) {
  const args = { topics: [], advertised: [], subprotocol: FoxgloveClient.SUPPORTED_SUBPROTOCOL, messages: 20, timeout: 20 };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    if (a === "--subprotocol") args.subprotocol = argv[++i];
    else if (a === "--messages") args.messages = Number(argv[++i]);
    else if (a === "--timeout") args.timeout = Number(argv[++i]);
    else if (a === "--advertised") args.advertised.push(argv[++i]);
    else if (args.url === undefined) args.url = a;
    else args.topics.push(a);
  }
  if (args.url === undefined || args.topics.length === 0) {
    throw new Error("usage: foxglove_reference_client.mjs URL TOPIC [TOPIC ...] [--subprotocol NAME] [--messages N] [--timeout S]");
  }
  return args;
}

const args = parseArgs(process.argv.slice(2));
// schemars writes draft 2020-12 with formats of its own (uint64, double):
// the types and ranges are checked, the format names are not.
const ajv = new Ajv2020({ strict: false, validateFormats: false });
const decoder = new TextDecoder();
const result = {
  offered: args.subprotocol,
  subprotocol: null,
  server_info: null,
  advertised: {},
  channels: {},
  received: {},
  schema_errors: [],
  statuses: [],
};
const wanted = new Set(args.topics);
const byChannel = new Map(); // channel id -> { topic, validate }
const bySubscription = new Map(); // subscription id -> topic
let published = false;

const ws = new WebSocket(args.url, [args.subprotocol]);
const client = new FoxgloveClient({ ws });

function done() {
  return (
    args.topics.every((t) => (result.received[t] ?? []).length >= args.messages) &&
    published &&
    result.statuses.length > 0 &&
    args.advertised.every((t) => t in result.channels)
  );
}

function finish(code) {
  process.stdout.write(JSON.stringify(result) + "\n");
  client.close();
  process.exit(code);
}

const timer = setTimeout(() => {
  process.stderr.write(`timed out after ${args.timeout} s\n`);
  finish(1);
}, args.timeout * 1000);

client.on("open", () => {
  result.subprotocol = ws.protocol;
});
client.on("error", (e) => {
  process.stderr.write(`client error: ${e?.message ?? e}\n`);
});
client.on("close", (event) => {
  if (!done()) {
    process.stderr.write(`closed: ${event?.code} ${event?.reason}\n`);
    clearTimeout(timer);
    finish(1);
  }
});
client.on("serverInfo", (info) => {
  result.server_info = info;
  // A read-only server offers no clientPublish: a client that tries
  // anyway must be refused (a status message), never heard.
  const channel = client.advertise({ topic: "/rtg/1/cmd", encoding: "json", schemaName: "rtg.ActuatorCommand" });
  client.sendMessage(channel, new TextEncoder().encode(JSON.stringify({ skew_displacement_m: 0.4 })));
  published = true;
});
client.on("status", (status) => {
  result.statuses.push(status.message);
  if (done()) {
    clearTimeout(timer);
    finish(0);
  }
});
client.on("advertise", (channels) => {
  for (const c of channels) {
    const schema = JSON.parse(c.schema);
    result.channels[c.topic] = { schemaName: c.schemaName, schema };
    if (!wanted.has(c.topic)) continue;
    result.advertised[c.topic] = {
      encoding: c.encoding,
      schemaName: c.schemaName,
      schemaEncoding: c.schemaEncoding,
      properties: Object.keys(schema.properties ?? {}),
    };
    byChannel.set(c.id, { topic: c.topic, validate: ajv.compile(schema) });
    bySubscription.set(client.subscribe(c.id), c.topic);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = bySubscription.get(subscriptionId);
  if (topic === undefined) return;
  const channel = [...byChannel.values()].find((c) => c.topic === topic);
  const message = JSON.parse(decoder.decode(data));
  if (!channel.validate(message)) {
    result.schema_errors.push({ topic, errors: channel.validate.errors });
  }
  const list = (result.received[topic] ??= []);
  if (list.length < args.messages) {
    list.push({ log_time_ns: timestamp.toString(), message });
  }
  if (done()) {
    clearTimeout(timer);
    finish(0);
  }
});
