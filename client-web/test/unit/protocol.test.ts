// Every message the client builds is valid against protocol/schema/protocol.schema.json, and the
// readers accept what the schema's valid examples hold and reject broken frames.
import assert from "node:assert/strict";
import { readdirSync, readFileSync } from "node:fs";
import { join } from "node:path";
import { test } from "node:test";
import * as P from "../../src/protocol.js";
import { schemaDir, validateClientMessage, validateFrameHeader, validateServerMessage } from "./schema.js";

const camera: P.CameraState = { eye: [128, -40, 190], target: [128, 32, 32], up: [0, 0, 1], projection: "perspective",
                                fov_y_deg: 45, ortho_height: 1, near: 1, far: 2000 };
const tf: P.TransferFunctionState = { field: "rbc", dt_ref: 0.5, domain: "data",
                                      colour: [[0, 0.5, 0.1, 0.1], [255, 1, 0.3, 0.2]], opacity: [[0, 0], [64, 0], [255, 0.6]] };
const render: P.RenderState = { mode: "ipbr", lr: 2, ensembles: 4, estimator: "expected", target_quality: { psnr_db: 40 },
                                codec: "png", jpeg_quality_moving: 70, jpeg_quality_still: 95, resolution_scale_moving: 0.5 };

const built: [string, P.ClientMessage][] = [
  ["hello", P.hello({ width: 1280, height: 720 }, 2, 1)],
  ["hello, fractional size and odd ratio", P.hello({ width: 300.6, height: 0 }, 0)],
  ["resize", P.resize({ width: 800, height: 600 }, 1.5, 2)],
  ["open", P.open("bloodflow", "o1")],
  ["camera", P.camera(camera, 3)],
  ["camera, orthographic", P.camera({ ...camera, projection: "orthographic", ortho_height: 50 })],
  ["time, step", P.time({ step: 12 }, 4)],
  ["time, all", P.time({ step: 1, play: true, rate: 5, loop: false })],
  ["transfer function", P.transferFunction(tf, 5)],
  ["transfer function preset", P.transferFunctionPreset("rbc", "rbc", 6)],
  ["render, one key", P.render({ mode: "auto" }, 7)],
  ["render, whole state", P.render(render)],
  ["render, ensembles target", P.render({ target_quality: { ensembles: 256 } })],
  ["ack", P.ack(17)],
  ["stats request", P.statsRequest(8)],
  ["histogram request", P.histogramRequest("rbc", 4, 128, 9)],
  ["histogram request, defaults", P.histogramRequest("rbc")],
  ["ping", P.ping(10)],
];

for (const [name, message] of built) {
  test(`built message is valid: ${name}`, () => {
    assert.equal(validateClientMessage(message), null);
    // What goes on the wire is its JSON text; it must round-trip unchanged.
    assert.deepEqual(JSON.parse(JSON.stringify(message)), message);
  });
}

test("the schema check is not vacuous: broken messages fail it", () => {
  assert.notEqual(validateClientMessage({ ...P.camera(camera), fov: 30 }), null, "unknown key");
  assert.notEqual(validateClientMessage({ ...P.camera(camera), fov_y_deg: 200 }), null, "out of range");
  assert.notEqual(validateClientMessage({ ...P.transferFunction(tf), color: tf.colour }), null, "American spelling");
  assert.notEqual(validateClientMessage({ type: "render" }), null, "empty partial update");
  assert.notEqual(validateClientMessage({ ...P.hello({ width: 1, height: 1 }, 1), protocol: 2 }), null);
});

test("hello clamps what the protocol cannot carry", () => {
  const m = P.hello({ width: 0, height: 99999.4 }, 40);
  assert.deepEqual(m.viewport, { width: 1, height: 16384 });
  assert.equal(m.device_pixel_ratio, 16);
  assert.equal(P.hello({ width: 10, height: 10 }, Number.NaN).device_pixel_ratio, 1);
});

test("partial updates keep only the keys given and refuse to be empty", () => {
  assert.deepEqual(P.time({ play: false }), { type: "time", play: false });
  assert.deepEqual(P.render({ lr: 3, jpeg_quality_still: 90 }), { type: "render", lr: 3, jpeg_quality_still: 90 });
  assert.throws(() => P.time({}), RangeError);
  assert.throws(() => P.render({}), RangeError);
});

test("builders copy their inputs, so later edits never alter a sent message", () => {
  const state = structuredClone(tf);
  const m = P.transferFunction(state);
  state.opacity[0][1] = 0.9;
  assert.equal((m.opacity as number[][])[0][1], 0);
});

test("parseServerMessage reads every valid server example of the schema", () => {
  const files = readdirSync(join(schemaDir, "examples")).filter((f) => f.startsWith("server_message.valid."));
  assert.ok(files.length >= 5, `found ${files.length} examples`);
  for (const file of files) {
    const text = readFileSync(join(schemaDir, "examples", file), "utf8");
    assert.equal(validateServerMessage(JSON.parse(text)), null, file);
    const m = P.parseServerMessage(text);
    assert.equal(m.type, JSON.parse(text).type, file);
  }
});

test("parseServerMessage rejects what it cannot read, with the reason", () => {
  assert.throws(() => P.parseServerMessage("{"), /not JSON/);
  assert.throws(() => P.parseServerMessage("[1]"), /not a JSON object/);
  assert.throws(() => P.parseServerMessage('{"type": "hello", "request_id": null}'), /unknown type/);
  assert.throws(() => P.parseServerMessage('{"type": "pong"}'), /request_id missing/);
});

const header: P.FrameHeader = { type: "frame", frame: 42, request_id: 12, step: 3, renderer: "ipbr", ensembles: 16,
                                width: 640, height: 360, codec: "jpeg", render_ms: 35.2, encode_ms: 2.1, still: false,
                                image_bytes: 6, script_command: null };
const jpeg = new Uint8Array([0xff, 0xd8, 0xff, 0xe0, 0x00, 0x10]);

test("frames decode as section 7 lays them out", () => {
  assert.equal(validateFrameHeader(header), null);
  const buffer = P.encodeFrame(header, jpeg);
  const view = new DataView(buffer);
  const length = view.getUint32(0, true);
  assert.equal(buffer.byteLength, 4 + length + jpeg.length);
  const decoded = P.decodeFrame(buffer);
  assert.deepEqual(decoded.header, header);
  assert.deepEqual([...decoded.image], [...jpeg]);
  const png = new Uint8Array([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0]);
  assert.equal(P.decodeFrame(P.encodeFrame({ ...header, codec: "png", image_bytes: png.length }, png)).header.codec, "png");
});

test("broken frames are rejected, each with its reason", () => {
  assert.throws(() => P.decodeFrame(new ArrayBuffer(3)), /shorter than the 4-byte length/);
  const good = new Uint8Array(P.encodeFrame(header, jpeg));
  const withLength = (n: number) => { const b = good.slice(); new DataView(b.buffer).setUint32(0, n, true); return b.buffer; };
  assert.throws(() => P.decodeFrame(withLength(1)), /outside \[2, 65536\]/);
  assert.throws(() => P.decodeFrame(withLength(70000)), /outside/);
  assert.throws(() => P.decodeFrame(withLength(good.length)), /runs past the message/);
  assert.throws(() => P.decodeFrame(P.encodeFrame({ ...header, image_bytes: 7 }, jpeg)), /image_bytes/);
  assert.throws(() => P.decodeFrame(P.encodeFrame({ ...header, codec: "png" }, jpeg)), /png signature/);
  assert.throws(() => P.decodeFrame(P.encodeFrame({ ...header, frame: 0 }, jpeg)), /not a frame id/);
  const notJson = new Uint8Array(4 + 3 + jpeg.length);
  new DataView(notJson.buffer).setUint32(0, 3, true);
  notJson.set([0x7b, 0x7b, 0x7d], 4);
  assert.throws(() => P.decodeFrame(notJson.buffer), /not JSON/);
});
