// node --test: decoding and validation here; the live part runs when a Python publisher
// drives it (tests/test_pose_stream_node.py sets OMS_POSE_ENDPOINT and OMS_POSE_COUNT).
"use strict";

const test = require("node:test");
const assert = require("node:assert/strict");
const { encode } = require("@msgpack/msgpack");
const { PoseSubscriber, decodePose, MessageError, N_LANDMARKS } = require("..");

function f64le(values) {
  const buf = new Uint8Array(values.length * 8);
  const view = new DataView(buf.buffer);
  values.forEach((v, i) => view.setFloat64(i * 8, v, true));
  return buf;
}

function f32le(values) {
  const buf = new Uint8Array(values.length * 4);
  const view = new DataView(buf.buffer);
  values.forEach((v, i) => view.setFloat32(i * 4, v, true));
  return buf;
}

// The pattern the Python driver publishes: position k of landmark j = index + 0.01 (3j + k),
// landmark 12 missing (NaN position and confidence); confidence 0.5; views j % 4.
function expectedPosition(index, j, k) {
  return j === 12 ? NaN : index + 0.01 * (3 * j + k);
}

function poseBody(overrides = {}, animalOverrides = {}) {
  const positions = [];
  for (let j = 0; j < N_LANDMARKS; j++) for (let k = 0; k < 3; k++) positions.push(expectedPosition(7, j, k));
  return {
    format: "oms-pose-stream", version: 1, type: "pose", seq: 3, session: "s", trigger_index: 7,
    trigger_time_ns: 1765800000123456789n, trigger_clock: "CLOCK_REALTIME",
    publish_time_ns: 1765800000123999999n, publish_clock: "CLOCK_REALTIME",
    animals: [{
      id: 0, positions: f64le(positions), confidence: f32le(Array.from({ length: 13 }, (_, j) => (j === 12 ? NaN : 0.5))),
      views: Uint8Array.from({ length: 13 }, (_, j) => j % 4), ...animalOverrides,
    }],
    ...overrides,
  };
}

const pack = (body) => encode(body, { useBigInt64: true });

function checkPattern(pose) {
  assert.equal(pose.animals.length, 1);
  const a = pose.animals[0];
  assert.equal(a.positions.length, 39);
  for (let j = 0; j < N_LANDMARKS; j++) {
    for (let k = 0; k < 3; k++) {
      const want = expectedPosition(pose.triggerIndex, j, k);
      if (Number.isNaN(want)) assert.ok(Number.isNaN(a.positions[3 * j + k]));
      else assert.ok(Math.abs(a.positions[3 * j + k] - want) < 1e-12, `landmark ${j} axis ${k}`);
    }
    assert.equal(a.views[j], j % 4);
    if (j === 12) assert.ok(Number.isNaN(a.confidence[j]));
    else assert.ok(Math.abs(a.confidence[j] - 0.5) < 1e-7);
  }
}

test("decodes a pose: BigInt times, float64 positions, NaN kept", () => {
  const pose = decodePose(pack(poseBody()));
  assert.equal(pose.triggerIndex, 7);
  assert.equal(pose.seq, 3);
  assert.equal(pose.triggerTimeNs, 1765800000123456789n);
  checkPattern(pose);
});

test("rejects messages that break the spec, naming the field", () => {
  assert.throws(() => decodePose(pack(poseBody({ version: 2 }))), { name: "Error", message: /field 'version' = 2/ });
  assert.throws(() => decodePose(pack(poseBody({}, { positions: new Uint8Array(300) }))),
    (err) => err instanceof MessageError && /animals\[0\]\.positions: 300 bytes, expected 312/.test(err.message));
  assert.throws(() => decodePose(pack(poseBody({ trigger_index: -1 }))), /field 'trigger_index' = -1/);
  assert.throws(() => decodePose(Uint8Array.from([0xc1])), /body is not msgpack/);
});

test("a subscriber counts and skips bad messages, counts gaps in seq", () => {
  const errors = [];
  const sub = new PoseSubscriber("tcp://127.0.0.1:1", { onError: (e) => errors.push(e.message) });
  try {
    assert.equal(sub.handle([Buffer.from("pose"), Buffer.from("garbage")]), null);
    assert.equal(sub.handle([Buffer.from("nope"), pack(poseBody())]), null);
    assert.equal(sub.handle([Buffer.from("pose")]), null);
    assert.equal(sub.rejected, 3);
    assert.match(errors[1], /topic 'nope'/);
    assert.equal(sub.handle([Buffer.from("pose"), pack(poseBody({ seq: 1 }))]).seq, 1);
    assert.equal(sub.handle([Buffer.from("pose"), pack(poseBody({ seq: 5 }))]).seq, 5);
    assert.equal(sub.lost, 3);
    assert.equal(sub.received, 2);
  } finally {
    sub.close();
  }
});

const endpoint = process.env.OMS_POSE_ENDPOINT;
test("receives meta and poses from a live Python publisher", { skip: endpoint ? false : "OMS_POSE_ENDPOINT not set (tests/test_pose_stream_node.py sets it)", timeout: 60000 }, async () => {
  const count = Number(process.env.OMS_POSE_COUNT || "20");
  const sub = new PoseSubscriber(endpoint);
  try {
    let last = null;
    for (let n = 0; n < count; n++) {
      const pose = await sub.receive();
      checkPattern(pose);
      if (last !== null) assert.ok(pose.triggerIndex > last.triggerIndex);
      assert.ok(pose.receivedNs > 0n);
      last = pose;
    }
    assert.ok(sub.meta !== null, "meta arrived");
    assert.deepEqual(sub.meta.landmarks.slice(0, 3), ["nose", "head", "neck"]);
    assert.equal(sub.meta.skeleton.length, 12);
    assert.equal(sub.rejected, 0);
    process.stdout.write(`OMS_NODE_RECEIVED ${count} last_index ${last.triggerIndex} lost ${sub.lost}\n`);
  } finally {
    sub.close();
  }
});
