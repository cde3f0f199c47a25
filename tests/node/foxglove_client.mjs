// An independent Foxglove WebSocket client for tests/tests/foxglove_live.rs: the npm package
// @foxglove/ws-protocol (FoxgloveClient) over the npm `ws` WebSocket, none of our code.
//
// node tests/node/foxglove_client.mjs --url ws://127.0.0.1:PORT --topics /a,/b --out FILE
//        [--mode read|block] [--max-s 120]
//
// It subscribes to every advertised channel whose topic is listed and prints one line
// `subscribed <n>` on stdout once all listed topics are subscribed (the test waits for it).
// mode read: writes one JSON line per message to FILE:
//   {"topic": ..., "log_time": "<ns as a decimal string>", "msg": <the decoded JSON message>}
//   preceded by one line {"advertise": [<the channels as advertised>]}; it exits 0 when the
//   server closes the connection (the daemon stopped), or after --max-s seconds (exit 3).
// mode block: subscribes, then stops reading its socket for good (a client that hangs): the
//   kernel buffers fill and the server can no longer write to it. It exits after --max-s or
//   when killed.
import fs from "node:fs";
import wsp from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsp;

function arg(name, dflt) {
  const i = process.argv.indexOf(`--${name}`);
  if (i < 0 || i + 1 >= process.argv.length) {
    if (dflt === undefined) {
      console.error(`missing --${name}`);
      process.exit(2);
    }
    return dflt;
  }
  return process.argv[i + 1];
}

const url = arg("url");
const topics = new Set(arg("topics").split(",").filter((t) => t.length > 0));
const out = fs.openSync(arg("out"), "w");
const mode = arg("mode", "read");
const maxS = Number(arg("max-s", "120"));

// The Foxglove SDK's server (0.30) accepts only the subprotocols `foxglove.sdk.v1` and
// `foxglove.sdk.v1.1`, not the `foxglove.websocket.v1` this package names; `foxglove.sdk.v1` is
// the same message set with inline schemas, which this package's parser reads. Offering only it
// keeps the server from choosing v1.1 (schema tables, which this package does not know).
const SUBPROTOCOL = "foxglove.sdk.v1";
const ws = new WebSocket(url, [SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
if (process.env.FOXGLOVE_CLIENT_DEBUG) {
  ws.on("open", () => console.error(`open, protocol ${ws.protocol}`));
  ws.on("message", (d, bin) => console.error(`raw ${bin ? "binary" : "text"} ${String(d).slice(0, 200)}`));
  ws.on("close", (c, r) => console.error(`close ${c} ${r}`));
}
const decoder = new TextDecoder();
const subs = new Map(); // subscription id -> topic
let blocked = false;

client.on("error", (e) => {
  console.error(`client error: ${e}`);
});
client.on("advertise", (channels) => {
  fs.writeSync(out, JSON.stringify({ advertise: channels }) + "\n");
  if (process.env.FOXGLOVE_CLIENT_DEBUG) console.error(`advertise ${channels.map((c) => c.topic)}`);
  for (const ch of channels) {
    if (topics.has(ch.topic) && ![...subs.values()].includes(ch.topic)) {
      subs.set(client.subscribe(ch.id), ch.topic);
    }
  }
  if (subs.size === topics.size) {
    console.log(`subscribed ${subs.size}`);
    if (mode === "block" && !blocked) {
      blocked = true;
      // Stop reading for good: what a hung viewer does to the server.
      ws._socket.pause();
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = subs.get(subscriptionId);
  const text = decoder.decode(data);
  fs.writeSync(
    out,
    `{"topic":${JSON.stringify(topic)},"log_time":"${timestamp}","msg":${text}}\n`,
  );
});
client.on("close", () => {
  fs.closeSync(out);
  process.exit(0);
});
setTimeout(() => {
  console.error(`no close after ${maxS} s`);
  process.exit(3);
}, maxS * 1000);
