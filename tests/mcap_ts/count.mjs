// Messages, payload bytes, schema name and first log/publish time (ns, as a string) per topic of
// an MCAP, read with @mcap/core's indexed reader (what Foxglove uses); zstd chunks decompressed by
// fzstd. Prints one JSON object.
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";
import { open } from "node:fs/promises";

const handle = await open(process.argv[2], "r");
const size = (await handle.stat()).size;
const readable = {
  size: async () => BigInt(size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await handle.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
});
const topics = {};
for (const ch of reader.channelsById.values()) {
  const schema = reader.schemasById.get(ch.schemaId);
  topics[ch.topic] = { messages: 0, bytes: 0, schema: schema ? schema.name : "", first_log_time: null,
                       first_publish_time: null };
}
for await (const msg of reader.readMessages()) {
  const t = topics[reader.channelsById.get(msg.channelId).topic];
  t.messages += 1;
  t.bytes += msg.data.length;
  if (t.first_log_time === null || msg.logTime < BigInt(t.first_log_time)) {
    t.first_log_time = msg.logTime.toString();
    t.first_publish_time = msg.publishTime.toString();
  }
}
console.log(JSON.stringify(topics));
await handle.close();
