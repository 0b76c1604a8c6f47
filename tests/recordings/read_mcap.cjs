// Independent reader for the tests: @mcap/core's streaming reader (tolerates a missing summary
// and footer), fzstd for zstd chunks, @foxglove/rosmsg + rosmsg2-serialization for CDR.
// Usage: node read_mcap.cjs FILE.mcap  ->  one JSON object per line:
//   {"type":"metadata",...} | {"type":"message","topic","schema","encoding","logTime","publishTime","data"}
// Numbers that do not fit a double (log times) are written as strings; typed arrays as arrays.
"use strict";
const fs = require("fs");
const { McapStreamReader } = require("@mcap/core");
const fzstd = require("fzstd");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

const reader = new McapStreamReader({
  decompressHandlers: { zstd: (buf) => fzstd.decompress(buf) },
});
reader.append(new Uint8Array(fs.readFileSync(process.argv[2])));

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

const schemas = new Map();
const channels = new Map();
const decoders = new Map();
const out = [];
let complete = false;
for (let record; (record = reader.nextRecord()); ) {
  if (record.type === "Schema") schemas.set(record.id, record);
  else if (record.type === "Channel") channels.set(record.id, record);
  else if (record.type === "Metadata") {
    out.push(JSON.stringify({ type: "metadata", name: record.name, metadata: Object.fromEntries(record.metadata) }));
  } else if (record.type === "DataEnd") complete = true;  // a killed recorder's file: footer, no DataEnd
  else if (record.type === "Message") {
    const ch = channels.get(record.channelId);
    const schema = schemas.get(ch.schemaId);
    let data;
    if (ch.messageEncoding === "cdr" && schema && schema.encoding === "ros2msg") {
      let dec = decoders.get(schema.id);
      if (!dec) {
        dec = new MessageReader(parse(new TextDecoder().decode(schema.data), { ros2: true }));
        decoders.set(schema.id, dec);
      }
      data = plain(dec.readMessage(record.data));
    } else if (ch.messageEncoding === "json") {
      data = JSON.parse(new TextDecoder().decode(record.data));
    } else {
      data = Buffer.from(record.data).toString("hex");
    }
    out.push(JSON.stringify({
      type: "message", topic: ch.topic, schema: schema ? schema.name : "",
      encoding: ch.messageEncoding, logTime: record.logTime.toString(),
      publishTime: record.publishTime.toString(), data,
    }));
  }
}
out.push(JSON.stringify({ type: "end", complete }));
process.stdout.write(out.join("\n") + "\n");
