// A Foxglove WebSocket client built on Foxglove's own library (@foxglove/ws-protocol, with ws), for
// test/test_live.py: node client.mjs URL SUBPROTOCOL
// Subscribes to every channel as it is advertised, and when the server closes the connection prints one JSON
// line: the subprotocol agreed, and per topic the message count and the SHA-256 of the payloads in order.
import { createHash } from "node:crypto";
import protocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = protocol;

const [url, subprotocol] = process.argv.slice(2);
const deadline = Date.now() + 120_000;

function connect() {
  const ws = new WebSocket(url, [subprotocol]);
  ws.on("error", () => {}); // a refused connection (the server not up yet): retried below
  const client = new FoxgloveClient({ ws });
  const topics = new Map(); // subscription id -> topic
  const counts = {};
  const hashes = {};
  let opened = false;
  client.on("open", () => {
    opened = true;
  });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      topics.set(client.subscribe(ch.id), ch.topic);
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const topic = topics.get(subscriptionId);
    counts[topic] = (counts[topic] ?? 0) + 1;
    (hashes[topic] ??= createHash("sha256")).update(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  });
  client.on("close", () => {
    if (!opened) {
      if (Date.now() > deadline) {
        console.error(`no connection to ${url}`);
        process.exit(1);
      }
      setTimeout(connect, 100);
      return;
    }
    const digests = Object.fromEntries(Object.entries(hashes).map(([t, h]) => [t, h.digest("hex")]));
    console.log(JSON.stringify({ subprotocol: ws.protocol, counts, digests }));
    process.exit(0);
  });
}

connect();
