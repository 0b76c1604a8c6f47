// Foxglove's own client for the tests: @foxglove/ws-protocol's FoxgloveClient over `ws`, decoding
// with @foxglove/rosmsg + rosmsg2-serialization, as the Foxglove app does.
// Usage: node view_client.cjs ws://HOST:PORT TOPIC[,TOPIC...] N  ->  one JSON object per line:
//   {"type":"subscribed","topic","schemaName","encoding"} | {"type":"message","topic","logTime","data"}
// Exits 0 once each topic gave N messages, 3 after 60 s without.
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

const [url, topicsArg, countArg] = process.argv.slice(2);
const wanted = topicsArg.split(",");
const count = Number(countArg);

function plain(value) {
  if (typeof value === "bigint") return value.toString();
  if (ArrayBuffer.isView(value)) return Array.from(value, plain);
  if (Array.isArray(value)) return value.map(plain);
  if (value && typeof value === "object") {
    const out = {};
    for (const [k, v] of Object.entries(value)) out[k] = plain(v);
    return out;
  }
  return value;
}

const client = new FoxgloveClient({
  // the foxglove-sdk server speaks the same protocol under the name foxglove.sdk.v1
  ws: new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
const subs = new Map();
const seen = new Map(wanted.map((t) => [t, 0]));
client.on("advertise", (channels) => {
  for (const ch of channels) {
    if (!seen.has(ch.topic) || [...subs.values()].some((s) => s.topic === ch.topic)) continue;
    const id = client.subscribe(ch.id);
    const reader = new MessageReader(parse(ch.schema, { ros2: true }));
    subs.set(id, { topic: ch.topic, reader });
    console.log(JSON.stringify({ type: "subscribed", topic: ch.topic, schemaName: ch.schemaName,
                                 encoding: ch.encoding, schemaEncoding: ch.schemaEncoding }));
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const s = subs.get(subscriptionId);
  if (!s) return;
  const msg = s.reader.readMessage(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  console.log(JSON.stringify({ type: "message", topic: s.topic, logTime: timestamp.toString(),
                               data: plain(msg) }));
  seen.set(s.topic, seen.get(s.topic) + 1);
  if ([...seen.values()].every((n) => n >= count)) {
    client.close();
    process.exit(0);
  }
});
client.on("error", (e) => { console.error(String(e)); });
setTimeout(() => { console.error("timeout: " + JSON.stringify([...seen])); process.exit(3); }, 60000);
