#!/usr/bin/env node
// Subscribe to an axisbridge hub and decode every topic it publishes
// (docs/protocol.md): skeleton/<actor>, bvh/<actor>, calc/<actor>, status.
//
//   node subscriber.mjs [ENDPOINT] [--topic PREFIX]... [--count N] [--json] [--timeout SECONDS]
//
// ENDPOINT defaults to tcp://127.0.0.1:7100. One line per message: a summary,
// or with --json the whole decoded message as one JSON object (float32 arrays
// as numbers, rows as arrays; 64-bit stamps as decimal strings).

import { endianness } from "node:os";
import { decode } from "@msgpack/msgpack";
import { Subscriber } from "zeromq";

const USAGE = "usage: node subscriber.mjs [ENDPOINT] [--topic PREFIX]... [--count N] [--json] [--timeout SECONDS]";

function parseArgs(argv) {
  const opts = { endpoint: "tcp://127.0.0.1:7100", topics: [], count: Infinity, json: false, timeout: 0 };
  for (let i = 0; i < argv.length; i++) {
    const arg = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) throw new Error(`${arg} needs a value`);
      return argv[++i];
    };
    if (arg === "--topic") opts.topics.push(value());
    else if (arg === "--count") opts.count = positive(arg, value(), true);
    else if (arg === "--timeout") opts.timeout = positive(arg, value(), false);
    else if (arg === "--json") opts.json = true;
    else if (arg === "-h" || arg === "--help") {
      console.log(USAGE);
      process.exit(0);
    } else if (arg.startsWith("-")) throw new Error(`unknown option ${arg}`);
    else opts.endpoint = arg;
  }
  if (opts.topics.length === 0) opts.topics.push(""); // every topic
  return opts;
}

function positive(name, text, integer) {
  const n = Number(text);
  if (!(n > 0) || (integer && !Number.isInteger(n))) throw new Error(`${name} expects a positive ${integer ? "integer" : "number"}, got ${text}`);
  return n;
}

// ------------------------------------------------------------- decoding

/** The little-endian float32 values of a msgpack `bin`, `width` per row.
 * `@msgpack/msgpack` returns a `bin` as a view into the message at whatever
 * byte offset the map put it (a Buffer when the message is one, as zeromq's
 * are), and Float32Array refuses an offset that is not a multiple of 4.
 * `new Uint8Array(bin)` copies it into a fresh buffer of its own, at offset 0
 * (`bin.slice()` would not: on a Buffer it is a view, not a copy).
 * Float32Array reads the platform's byte order, checked at start. */
function floats(bin, width, field) {
  if (!(bin instanceof Uint8Array)) throw new Error(`field ${field}: expected msgpack bin, got ${typeof bin}`);
  if (bin.byteLength % (4 * width) !== 0) throw new Error(`field ${field}: ${bin.byteLength} bytes is not a whole number of ${width}-float rows`);
  return new Float32Array(new Uint8Array(bin).buffer);
}

/** [[x, y, z], ...] from a flat row-major array. */
function rows(flat, width) {
  const out = [];
  for (let i = 0; i < flat.length; i += width) out.push(Array.from(flat.subarray(i, i + width)));
  return out;
}

/** A 64-bit integer as BigInt: `useBigInt64` decodes msgpack int64/uint64 as
 * BigInt (stamps are about 1.8e18, beyond float64's exact 2^53); smaller
 * integers come as numbers. */
const big = (v) => (typeof v === "bigint" ? v : BigInt(v));

/** What the rest of a client needs from a skeleton/ message. */
function skeletonInfo(msg) {
  const joints = msg.joints;
  const channels = msg.channels;
  const offsets = msg.offsets instanceof Uint8Array ? rows(floats(msg.offsets, 3, "offsets"), 3) : msg.offsets;
  const names = joints.flatMap((j, k) => channels[k].map((c) => `${j}.${c}`));
  const root = msg.parents.indexOf(-1);
  let first = 0; // index of the root's first channel in a bvh/ values line
  for (let k = 0; k < root; k++) first += channels[k].length;
  return { joints, parents: msg.parents, offsets, channels, names, root, rootFirst: first, calcBones: msg.calc_bones ?? [], frameTime: msg.frame_time };
}

/** The root joint's position (cm, BVH axes X north, Y up, Z east) and named
 * rotation channels (degrees) from a bvh/ values line: a position channel
 * replaces the offset on its axis. */
function rootPose(info, values) {
  const position = info.offsets[info.root].slice();
  const rotation = {};
  info.channels[info.root].forEach((c, k) => {
    const v = values[info.rootFirst + k];
    if (c.endsWith("position")) position["XYZ".indexOf(c[0])] = v;
    else rotation[c] = v;
  });
  return { position, rotation };
}

/** Calc bone names: the skeleton's calc_bones when `bones` matches, else bone01, bone02... (docs/protocol.md). */
function calcNames(info, n) {
  if (info.calcBones.length === n) return info.calcBones;
  return Array.from({ length: n }, (_, i) => `bone${String(i + 1).padStart(2, "0")}`);
}

const CALC_ARRAYS = [["X", 3], ["V", 3], ["Q", 4], ["A", 3], ["W", 3]];

/** One decoded message: the header fields, then the topic's own; null for a
 * bvh/ or calc/ message whose actor's skeleton is not known yet. */
function decodeMessage(topic, payload, skeletons) {
  const msg = decode(payload, { useBigInt64: true });
  const kind = topic.includes("/") ? topic.slice(0, topic.indexOf("/")) : topic;
  const out = { topic, kind, actor: msg.actor, seq: msg.seq, frame: msg.frame, t: msg.t, stamp_ns: big(msg.stamp_ns), pub_ns: big(msg.pub_ns) };
  if (kind === "skeleton") {
    const info = skeletonInfo(msg);
    skeletons.set(msg.actor, info);
    Object.assign(out, {
      joints: info.joints, parents: info.parents, offsets: info.offsets, channels: info.channels,
      end_sites: msg.end_sites, frame_time: msg.frame_time, calc_bones: info.calcBones, rotation_order: msg.rotation_order,
    });
  } else if (kind === "bvh" || kind === "calc") {
    const info = skeletons.get(msg.actor);
    if (info === undefined) return null; // decode only once the skeleton is known: it comes within a second
    out.epoch = msg.epoch ?? 0;
    if (kind === "bvh") {
      const values = floats(msg.values, 1, "values");
      if (values.length !== info.names.length) throw new Error(`${topic}: ${values.length} values, skeleton has ${info.names.length} channels`);
      out.values = Array.from(values);
      out.root = { joint: info.joints[info.root], ...rootPose(info, values) };
    } else {
      const n = msg.bones;
      out.bones = n;
      out.names = calcNames(info, n);
      for (const [key, width] of CALC_ARRAYS) {
        const flat = floats(msg[key], width, key);
        if (flat.length !== n * width) throw new Error(`${topic}: ${key} has ${flat.length / width} rows, bones is ${n}`);
        out[key] = rows(flat, width);
      }
      out.contact = msg.contact;
      const hips = Math.max(0, out.names.indexOf("Hips"));
      out.hips = { bone: out.names[hips], X: out.X[hips], Q: out.Q[hips] };
    }
  } else {
    for (const [k, v] of Object.entries(msg)) if (!(k in out) && k !== "v") out[k] = v; // status: fps, dropped, sources, ...
  }
  return out;
}

// -------------------------------------------------------------- printing

const f = (v, digits = 3) => v.toFixed(digits);
const vec = (a, digits = 3) => `(${a.map((v) => f(v, digits)).join(", ")})`;

function summary(m) {
  const head = `${m.topic} seq ${m.seq}`;
  const latencyMs = Number(m.pub_ns - m.stamp_ns) / 1e6;
  switch (m.kind) {
    case "skeleton":
      return `${head}: ${m.joints.length} joints, ${m.channels.flat().length} channels, ${m.calc_bones.length} calc bones, ` +
        `${m.frame_time > 0 ? f(1 / m.frame_time, 1) + " Hz" : "rate unknown"}, ${m.rotation_order}`;
    case "bvh":
      return `${head} frame ${m.frame} t ${f(m.t)} s epoch ${m.epoch}: ${m.root.joint} at ${vec(m.root.position, 2)} cm, ` +
        `in hub ${f(latencyMs, 2)} ms`;
    case "calc":
      return `${head} frame ${m.frame} t ${f(m.t)} s epoch ${m.epoch}: ${m.hips.bone} X ${vec(m.hips.X)} m (N, E, D), ` +
        `Q ${vec(m.hips.Q, 4)} (s, x, y, z), contact L ${f(m.contact[0], 2)} R ${f(m.contact[1], 2)}`;
    case "status":
      return `${head}: fps ${JSON.stringify(m.fps)}, sources ${JSON.stringify(m.sources)}, dropped ${JSON.stringify(m.dropped)}`;
    default:
      return `${head}: ${Object.keys(m).join(", ")}`;
  }
}

/** JSON with BigInt as a decimal string (JSON numbers are float64 in JavaScript). */
const toJson = (m) => JSON.stringify(m, (_k, v) => (typeof v === "bigint" ? v.toString() : v));

// ------------------------------------------------------------------ main

async function main() {
  let opts;
  try {
    opts = parseArgs(process.argv.slice(2));
  } catch (err) {
    console.error(`subscriber: ${err.message}\n${USAGE}`);
    process.exit(2);
  }
  if (endianness() !== "LE") throw new Error("this example reads float32 in the platform's byte order and needs a little-endian machine");
  const sock = new Subscriber(opts.timeout > 0 ? { receiveTimeout: opts.timeout * 1000 } : {});
  sock.connect(opts.endpoint);
  // bvh/ and calc/ need their actor's skeleton: take skeleton/ too, and print only what was asked for
  for (const t of new Set([...opts.topics, "skeleton/"])) sock.subscribe(t);
  const wanted = (topic) => opts.topics.some((t) => topic.startsWith(t));
  console.error(`subscriber: listening on ${opts.endpoint} for ${opts.topics.map((t) => JSON.stringify(t)).join(", ")}`);

  const skeletons = new Map();
  const lastSeq = new Map(); // topic -> last seq seen, to count drops
  let printed = 0;
  let waiting = 0;
  let lost = 0;
  try {
    while (printed < opts.count) {
      let topicBuf, payload;
      try {
        [topicBuf, payload] = await sock.receive();
      } catch (err) {
        if (err.code === "EAGAIN") throw new Error(`nothing received for ${opts.timeout} s from ${opts.endpoint}`);
        throw err;
      }
      const topic = topicBuf.toString("utf8");
      const m = decodeMessage(topic, payload, skeletons);
      const prev = lastSeq.get(topic);
      if (prev !== undefined && m !== null && m.seq > prev + 1) {
        lost += m.seq - prev - 1;
        console.error(`subscriber: ${topic}: ${m.seq - prev - 1} messages lost (seq ${prev} -> ${m.seq})`);
      }
      if (m === null) {
        waiting++;
        continue;
      }
      lastSeq.set(topic, m.seq);
      if (!wanted(topic)) continue;
      console.log(opts.json ? toJson(m) : summary(m));
      printed++;
    }
  } finally {
    sock.close();
    console.error(`subscriber: ${printed} messages decoded, ${waiting} skipped before their skeleton, ${lost} lost`);
  }
}

process.stdout.on("error", (err) => process.exit(err.code === "EPIPE" ? 0 : 1)); // a closed pipe (| head) ends the run

main().catch((err) => {
  console.error(`subscriber: ${err.message}`);
  process.exit(1);
});
