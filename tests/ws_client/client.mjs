// A foxglove.websocket.v1 client for the bridge's tests: @foxglove/ws-protocol's
// FoxgloveClient (the client open-source viewers such as Lichtblick use) over `ws`.
//
//   node client.mjs ws://127.0.0.1:PORT ['{"Authorization": "Bearer T"}']
//
// Commands arrive as JSON lines on stdin, events leave as JSON lines on stdout
// (binary payloads base64, 64-bit times as decimal strings); see tests/bridge_clients.py.
import readline from "node:readline";

import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const url = process.argv[2];
const headers = process.argv[3] ? JSON.parse(process.argv[3]) : {}; // extra handshake headers
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL], { headers });
const client = new FoxgloveClient({ ws });

function emit(event) {
  process.stdout.write(JSON.stringify(event) + "\n");
}

function b64(view) {
  return Buffer.from(view.buffer, view.byteOffset, view.byteLength).toString("base64");
}

client.on("open", () => emit({ event: "open", protocol: ws.protocol }));
client.on("serverInfo", (info) => emit({ event: "serverInfo", info }));
client.on("status", (status) => emit({ event: "status", status }));
client.on("advertise", (channels) => emit({ event: "advertise", channels }));
client.on("unadvertise", (channelIds) => emit({ event: "unadvertise", channelIds }));
client.on("parameterValues", (values) => emit({ event: "parameterValues", values }));
client.on("message", ({ subscriptionId, timestamp, data }) =>
  emit({ event: "message", subscriptionId, timestamp: timestamp.toString(), data: b64(data) }),
);
client.on("error", (error) => emit({ event: "error", message: String(error?.message ?? error) }));
client.on("close", (event) => {
  emit({ event: "close", code: event.code, reason: String(event.reason ?? "") });
  process.exit(0);
});
ws.on("unexpected-response", (_request, response) => {
  emit({ event: "rejected", status: response.statusCode });
  process.exit(0);
});

const lines = readline.createInterface({ input: process.stdin });
lines.on("line", (line) => {
  if (!line.trim()) return;
  const cmd = JSON.parse(line);
  switch (cmd.cmd) {
    case "subscribe":
      emit({ event: "subscribed", channelId: cmd.channelId, subscriptionId: client.subscribe(cmd.channelId) });
      break;
    case "unsubscribe":
      client.unsubscribe(cmd.subscriptionId);
      break;
    case "advertise":
      emit({
        event: "advertised",
        topic: cmd.topic,
        channelId: client.advertise({ topic: cmd.topic, encoding: cmd.encoding, schemaName: cmd.schemaName }),
      });
      break;
    case "unadvertise":
      client.unadvertise(cmd.channelId);
      break;
    case "publish":
      client.sendMessage(cmd.channelId, new Uint8Array(Buffer.from(cmd.data, "base64")));
      break;
    case "getParameters":
      client.getParameters(cmd.names, cmd.id);
      break;
    case "setParameters":
      client.setParameters(cmd.parameters, cmd.id);
      break;
    case "subscribeParameterUpdates":
      client.subscribeParameterUpdates(cmd.names);
      break;
    case "rawText":
      ws.send(cmd.text);
      break;
    case "rawBinary":
      ws.send(Buffer.from(cmd.data, "base64"));
      break;
    case "close":
      client.close();
      break;
    case "abort":
      ws.terminate(); // drops the TCP connection without a closing handshake
      process.exit(0);
      break;
    default:
      emit({ event: "error", message: `unknown command ${cmd.cmd}` });
  }
});
lines.on("close", () => process.exit(0));
