// Node.js client of the OpenMonkeyStudio pose stream (docs/pose-stream.md, protocol version 1).
//
//   const { PoseSubscriber } = require("oms-pose-stream");
//   const sub = new PoseSubscriber("tcp://127.0.0.1:5552");
//   for await (const pose of sub) { console.log(pose.triggerIndex, pose.animals[0].positions); }
//
// Messages are two frames, topic ("pose" | "meta") and a msgpack map. Positions are raw
// little-endian float64 bytes (13 x 3 per animal, metres, NaN missing), confidence float32,
// view counts uint8. Times are BigInt nanoseconds. A message that breaks the spec is counted
// (`rejected`), reported through `onError` and skipped; lost messages are counted from `seq`.
"use strict";

const zmq = require("zeromq");
const { decode } = require("@msgpack/msgpack");

const FORMAT = "oms-pose-stream";
const PROTOCOL_VERSION = 1;
const N_LANDMARKS = 13;

class MessageError extends Error {}

function field(body, name, check, what) {
  if (!(name in body)) throw new MessageError(`field '${name}' missing; expected ${what}`);
  const value = body[name];
  if (!check(value)) throw new MessageError(`field '${name}' = ${String(value).slice(0, 40)}: expected ${what}`);
  return value;
}

const isCount = (v) => (typeof v === "number" && Number.isInteger(v) && v >= 0) || (typeof v === "bigint" && v >= 0n);
const isString = (v) => typeof v === "string";
const isBytes = (v) => v instanceof Uint8Array;

function checkHeader(body, type) {
  if (body === null || typeof body !== "object" || Array.isArray(body) || body instanceof Uint8Array) {
    throw new MessageError("body is not a msgpack map");
  }
  if (body.format !== FORMAT) throw new MessageError(`field 'format' = ${body.format}: expected '${FORMAT}'`);
  if (body.version !== PROTOCOL_VERSION) {
    throw new MessageError(`field 'version' = ${body.version}: this client reads version ${PROTOCOL_VERSION}`);
  }
  if (body.type !== type) throw new MessageError(`field 'type' = ${body.type} on topic '${type}': expected '${type}'`);
}

// Copy into an aligned buffer: a msgpack bin is a view at any offset of the message.
function typed(bytes, Type, count, where) {
  if (!isBytes(bytes)) throw new MessageError(`${where}: expected bin`);
  if (bytes.byteLength !== count * Type.BYTES_PER_ELEMENT) {
    throw new MessageError(`${where}: ${bytes.byteLength} bytes, expected ${count * Type.BYTES_PER_ELEMENT}`);
  }
  const copy = new Uint8Array(bytes); // aligned, owns its buffer
  if (Type === Uint8Array) return copy;
  const view = new DataView(copy.buffer);
  const out = new Type(count);
  const get = Type === Float64Array ? (i) => view.getFloat64(i * 8, true) : (i) => view.getFloat32(i * 4, true);
  for (let i = 0; i < count; i++) out[i] = get(i);
  return out;
}

function decodeBody(payload) {
  try {
    return decode(payload, { useBigInt64: true });
  } catch (err) {
    throw new MessageError(`body is not msgpack (${err.message})`);
  }
}

const toBig = (v) => (typeof v === "bigint" ? v : BigInt(v));

function decodePose(payload, nLandmarks = N_LANDMARKS) {
  const body = decodeBody(payload);
  checkHeader(body, "pose");
  const animals = field(body, "animals", Array.isArray, "an array of animal maps").map((a, i) => {
    if (a === null || typeof a !== "object" || Array.isArray(a)) throw new MessageError(`animals[${i}]: expected a map`);
    return {
      id: Number(field(a, "id", isCount, "a non-negative integer")),
      positions: typed(a.positions, Float64Array, nLandmarks * 3, `animals[${i}].positions`),
      confidence: typed(a.confidence, Float32Array, nLandmarks, `animals[${i}].confidence`),
      views: typed(a.views, Uint8Array, nLandmarks, `animals[${i}].views`),
    };
  });
  return {
    session: field(body, "session", isString, "a string"),
    triggerIndex: Number(field(body, "trigger_index", isCount, "a non-negative integer")),
    triggerTimeNs: toBig(field(body, "trigger_time_ns", isCount, "a non-negative integer")),
    triggerClock: field(body, "trigger_clock", isString, "a clock name"),
    publishTimeNs: toBig(field(body, "publish_time_ns", isCount, "a non-negative integer")),
    publishClock: field(body, "publish_clock", isString, "a clock name"),
    seq: Number(field(body, "seq", isCount, "a non-negative integer")),
    animals,
  };
}

function decodeMeta(payload) {
  const body = decodeBody(payload);
  checkHeader(body, "meta");
  const landmarks = field(body, "landmarks", (v) => Array.isArray(v) && v.length > 0 && v.every(isString), "landmark names");
  const skeleton = field(body, "skeleton", Array.isArray, "an array of [parent, child] pairs");
  return {
    landmarks,
    skeleton,
    units: field(body, "units", (v) => v !== null && typeof v === "object", "a map"),
    clocks: field(body, "clocks", (v) => v !== null && typeof v === "object", "a map"),
    rigDigest: body.rig_digest ?? null,
    calibrationDigest: body.calibration_digest ?? null,
    metaIntervalS: field(body, "meta_interval_s", (v) => typeof v === "number" && v > 0, "a positive number"),
  };
}

class PoseSubscriber {
  constructor(endpoint, { rcvhwm = 1000, onError = null } = {}) {
    this.endpoint = endpoint;
    this.socket = new zmq.Subscriber({ receiveHighWaterMark: rcvhwm, linger: 0 });
    this.socket.connect(endpoint);
    this.socket.subscribe("meta");
    this.socket.subscribe("pose");
    this.meta = null;
    this.received = 0;
    this.rejected = 0;
    this.lost = 0;
    this.lastSeq = null;
    this.lastError = null;
    this.onError = onError;
  }

  // Decode one message; returns a pose, or null for meta and for rejected messages.
  handle(frames) {
    try {
      if (frames.length !== 2) throw new MessageError(`${frames.length} frames: expected 2 (topic, body)`);
      const topic = frames[0].toString();
      if (topic === "meta") {
        this.meta = decodeMeta(frames[1]);
        return null;
      }
      if (topic !== "pose") throw new MessageError(`topic '${topic.slice(0, 20)}': expected 'pose' or 'meta'`);
      const pose = decodePose(frames[1], this.meta ? this.meta.landmarks.length : N_LANDMARKS);
      pose.receivedNs = process.hrtime.bigint() - hrtimeOffset + realtimeOffset;
      if (this.lastSeq !== null && pose.seq > this.lastSeq + 1) this.lost += pose.seq - this.lastSeq - 1;
      this.lastSeq = pose.seq;
      this.received += 1;
      return pose;
    } catch (err) {
      if (!(err instanceof MessageError)) throw err;
      this.rejected += 1;
      this.lastError = err.message;
      if (this.onError) this.onError(err);
      return null;
    }
  }

  async receive() {
    for (;;) {
      const pose = this.handle(await this.socket.receive());
      if (pose !== null) return pose;
    }
  }

  async *[Symbol.asyncIterator]() {
    while (!this.socket.closed) yield await this.receive();
  }

  close() {
    this.socket.close();
  }
}

// CLOCK_REALTIME in ns without Date's millisecond resolution: anchor hrtime once.
const hrtimeOffset = process.hrtime.bigint();
const realtimeOffset = BigInt(Date.now()) * 1000000n;

module.exports = { PoseSubscriber, MessageError, decodePose, decodeMeta, FORMAT, PROTOCOL_VERSION, N_LANDMARKS };
