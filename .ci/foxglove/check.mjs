// Reads an sph recording along Foxglove's own code path, to prove that its reader and decoder
// accept the file: @mcap/core's McapIndexedReader (footer, summary, chunk and message indexes,
// chunk CRCs) with zstd chunks decompressed by @foxglove/wasm-zstd; every protobuf message
// decoded by protobufjs from the schema's own FileDescriptorSet (Root.fromDescriptor from
// protobufjs/ext/descriptor), /stats (json) parsed as JSON. Checks: log times non-decreasing in
// readMessages() order, counts equal to the summary's statistics, PointCloud stride × count =
// data length with every field inside the stride, and McapStreamReader (no index) seeing the
// same number of messages. What the channels mean is .ci/check_recording.py's job.
//
// Usage: node check.mjs FILE.mcap        (exits 1 with "check.mjs: FAIL: ..." on any failure)

import { open } from "node:fs/promises";
import { createReadStream } from "node:fs";
import { createRequire } from "node:module";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import zstd from "@foxglove/wasm-zstd";
import protobuf from "protobufjs";

// protobufjs/ext/descriptor is CommonJS without an "exports" map: load it the CommonJS way. It
// adds Root.fromDescriptor and exports the google.protobuf descriptor types.
const descriptor = createRequire(import.meta.url)("protobufjs/ext/descriptor");

class CheckError extends Error {}
const fail = (msg) => {
  throw new CheckError(msg);
};

const MAGIC = Buffer.from([0x89, 0x4d, 0x43, 0x41, 0x50, 0x30, 0x0d, 0x0a]); // "\x89MCAP0\r\n"

// PackedElementField.NumericType (foxglove/PackedElementField.proto) → size in bytes.
const NUMERIC_SIZE = { 1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8 };

/** An IReadable over a file handle: byte ranges read on demand, as a seekable source. */
function fileReadable(handle, fileSize) {
  return {
    size: async () => BigInt(fileSize),
    read: async (offset, length) => {
      if (offset < 0n || length < 0n || offset + length > BigInt(fileSize)) {
        fail(`read of ${length} bytes at ${offset} is past the end of the file (${fileSize})`);
      }
      const buf = new Uint8Array(Number(length));
      let done = 0;
      while (done < buf.length) {
        const { bytesRead } = await handle.read(
          buf,
          done,
          buf.length - done,
          Number(offset) + done,
        );
        if (bytesRead === 0) fail(`file ended at ${Number(offset) + done}`);
        done += bytesRead;
      }
      return buf;
    },
  };
}

const decompressHandlers = {
  zstd: (data, size) => {
    let out;
    try {
      out = zstd.decompress(data, Number(size));
    } catch (e) {
      const what = `a zstd chunk (${data.byteLength} bytes, ${size} uncompressed)`;
      fail(`${what} does not decompress: ${e.message}`);
    }
    if (BigInt(out.byteLength) !== size) {
      fail(`zstd chunk decompressed to ${out.byteLength} bytes, its record says ${size}`);
    }
    return out;
  },
};

/** Builds a decoder for each channel from its schema, the way Foxglove picks one. */
function decoderFor(channel, schema) {
  if (channel.messageEncoding === "json") {
    // /stats: JSON messages with a jsonschema schema, which Foxglove parses as JSON.
    if (schema && schema.encoding !== "jsonschema") {
      fail(`${channel.topic}: JSON channel with schema encoding ${schema.encoding}`);
    }
    const text = new TextDecoder("utf-8", { fatal: true });
    return (data) => JSON.parse(text.decode(data));
  }
  if (channel.messageEncoding !== "protobuf") {
    fail(`${channel.topic}: message encoding ${channel.messageEncoding}, not protobuf or json`);
  }
  if (!schema) fail(`${channel.topic}: protobuf channel without a schema`);
  if (schema.encoding !== "protobuf") {
    fail(`${channel.topic}: schema ${schema.name} has encoding ${schema.encoding}, not protobuf`);
  }
  let type;
  try {
    const set = descriptor.FileDescriptorSet.decode(schema.data);
    const root = protobuf.Root.fromDescriptor(set);
    root.resolveAll();
    type = root.lookupType(schema.name);
  } catch (e) {
    fail(`${channel.topic}: schema ${schema.name} does not build a protobufjs type: ${e.message}`);
  }
  return (data) => type.toObject(type.decode(data), { defaults: true });
}

function checkPointCloud(topic, msg, where) {
  const stride = msg.point_stride; // fromDescriptor keeps the .proto field names
  const { data, fields } = msg;
  if (typeof stride !== "number" || !(data instanceof Uint8Array) || !Array.isArray(fields)) {
    fail(`${where}: ${topic} lacks point_stride, data or fields`);
  }
  const len = msg.data.byteLength;
  if (stride === 0) {
    if (len !== 0) fail(`${where}: ${topic} has point_stride 0 and ${len} data bytes`);
    return 0;
  }
  const count = Math.floor(len / stride);
  if (stride * count !== len) {
    fail(`${where}: ${topic} data ${len} bytes is no multiple of stride ${stride}`);
  }
  if (msg.fields.length === 0) fail(`${where}: ${topic} has no fields`);
  for (const f of msg.fields) {
    const size = NUMERIC_SIZE[f.type];
    if (size === undefined) fail(`${where}: ${topic} field ${f.name} has numeric type ${f.type}`);
    if (f.offset + size > stride) {
      fail(
        `${where}: ${topic} field ${f.name} at ${f.offset} (+${size}) overruns stride ${stride}`,
      );
    }
  }
  return count;
}

async function readIndexed(path) {
  const handle = await open(path, "r");
  try {
    const { size } = await handle.stat();
    const tail = new Uint8Array(8);
    if (size >= 8) await handle.read(tail, 0, 8, size - 8);
    if (Buffer.compare(Buffer.from(tail), MAGIC) !== 0) {
      fail(
        `the file (${size} bytes) does not end with the MCAP magic: cut short or never closed, ` +
          `so it has no footer, summary or index for McapIndexedReader`,
      );
    }
    let reader;
    try {
      reader = await McapIndexedReader.Initialize({
        readable: fileReadable(handle, size),
        decompressHandlers,
      });
    } catch (e) {
      fail(`McapIndexedReader refuses the file (summary or index unusable): ${e.message}`);
    }
    if (reader.chunkIndexes.length === 0) fail("the summary indexes no chunks");
    if (!reader.statistics) fail("the summary has no Statistics record");
    const decoders = new Map();
    for (const [id, channel] of reader.channelsById) {
      decoders.set(id, decoderFor(channel, reader.schemasById.get(channel.schemaId)));
    }
    const counts = new Map();
    const points = new Map();
    let last = -1n;
    let total = 0;
    let inBody = false; // whether an error comes from our checks or from the reader
    try {
      for await (const m of reader.readMessages({ validateCrcs: true })) {
        inBody = true;
        const channel = reader.channelsById.get(m.channelId);
        if (!channel) fail(`message on unknown channel ${m.channelId}`);
        const where = `message ${total} (t = ${m.logTime} ns)`;
        if (m.logTime < last) fail(`${where}: log time goes back from ${last}`);
        last = m.logTime;
        let msg;
        try {
          msg = decoders.get(m.channelId)(m.data);
        } catch (e) {
          if (e instanceof CheckError) throw e;
          fail(`${where}: ${channel.topic} does not decode: ${e.message}`);
        }
        const schema = reader.schemasById.get(channel.schemaId);
        if (schema?.name === "foxglove.PointCloud") {
          const n = checkPointCloud(channel.topic, msg, where);
          points.set(channel.topic, (points.get(channel.topic) ?? 0) + n);
        }
        counts.set(m.channelId, (counts.get(m.channelId) ?? 0) + 1);
        total++;
        inBody = false;
      }
    } catch (e) {
      if (inBody && e instanceof CheckError) throw e;
      fail(`readMessages() fails after ${total} messages: ${e.message}`);
    }
    const stats = reader.statistics;
    if (BigInt(total) !== stats.messageCount) {
      fail(`read ${total} messages, the summary's statistics say ${stats.messageCount}`);
    }
    for (const [id, n] of stats.channelMessageCounts) {
      if (BigInt(counts.get(id) ?? 0) !== n) {
        fail(`channel ${id}: read ${counts.get(id) ?? 0} messages, statistics say ${n}`);
      }
    }
    let metadata = 0;
    for await (const _ of reader.readMetadata()) metadata++;
    if (metadata !== reader.metadataIndexes.length) {
      fail(
        `read ${metadata} metadata records, the summary indexes ${reader.metadataIndexes.length}`,
      );
    }
    return { reader, counts, points, total, metadata };
  } finally {
    await handle.close();
  }
}

async function readStream(path) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  let messages = 0;
  try {
    for await (const data of createReadStream(path, { highWaterMark: 1 << 20 })) {
      reader.append(data);
      for (let r; (r = reader.nextRecord()); ) if (r.type === "Message") messages++;
    }
  } catch (e) {
    fail(`McapStreamReader fails after ${messages} messages: ${e.message}`);
  }
  if (!reader.done())
    fail(`McapStreamReader: the file ends before its footer (${messages} messages)`);
  return messages;
}

async function main(path) {
  if (!path) fail("usage: node check.mjs FILE.mcap");
  await zstd.isLoaded;
  const { reader, counts, points, total, metadata } = await readIndexed(path);
  const streamed = await readStream(path);
  if (streamed !== total)
    fail(`McapStreamReader sees ${streamed} messages, the indexed reader ${total}`);

  console.log(
    `check.mjs: ${path}: ${reader.channelsById.size} channels, ${reader.chunkIndexes.length} chunks,` +
      ` ${metadata} metadata record(s), library "${reader.header.library}"`,
  );
  const channels = [...reader.channelsById.values()].sort((a, b) => a.topic.localeCompare(b.topic));
  for (const c of channels) {
    const s = reader.schemasById.get(c.schemaId);
    const n = counts.get(c.id) ?? 0;
    const pts = points.has(c.topic) ? `, ${points.get(c.topic)} points` : "";
    console.log(
      `  ${c.topic} → ${s?.name ?? "(no schema)"} (${c.messageEncoding}) → ${n} messages${pts}`,
    );
  }
  console.log(
    `check.mjs: ok: ${total} messages decoded in log-time order by McapIndexedReader + protobufjs;` +
      ` McapStreamReader agrees`,
  );
}

main(process.argv[2]).catch((e) => {
  const known = e instanceof CheckError || typeof e?.code === "string"; // ours, or a file error
  console.error(`check.mjs: FAIL: ${known ? e.message : (e.stack ?? e)}`);
  process.exit(1);
});
