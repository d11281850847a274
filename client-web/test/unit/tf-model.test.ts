// Transfer-function edits keep point lists sorted, bounded and non-empty, and every edited TF is
// a valid protocol message.
import assert from "node:assert/strict";
import { test } from "node:test";
import * as P from "../../src/protocol.js";
import * as T from "../../src/tf-model.js";
import { reconnectDelay, RECONNECT_FIRST_MS, RECONNECT_MAX_MS } from "../../src/connection.js";
import { validateClientMessage } from "./schema.js";

const range: T.Range = [0, 255];
const tf: P.TransferFunctionState = { field: "rbc", dt_ref: 1, domain: "data",
                                      colour: [[0, 0, 0, 1], [128, 1, 1, 1], [255, 1, 0, 0]], opacity: [[0, 0], [100, 0.2], [255, 0.8]] };

const sorted = (points: number[][]) => points.every((p, i) => i === 0 || points[i - 1][0] <= p[0]);

test("a point cannot be dragged past its neighbours or out of range", () => {
  const moved = T.moveOpacityPoint(tf.opacity, 1, 400, 1.7, range);
  assert.deepEqual(moved[1], [255, 1]);
  assert.ok(sorted(moved));
  assert.deepEqual(T.moveOpacityPoint(tf.opacity, 0, -50, -1, range)[0], [0, 0]);
  assert.deepEqual(T.moveColourPoint(tf.colour, 1, -5, range)[1], [0, 1, 1, 1]);
  assert.deepEqual(tf.opacity[1], [100, 0.2], "the input is not modified");
});

test("inserting keeps the order and respects the point limit", () => {
  const { points, index } = T.insertSorted<P.OpacityPoint>(tf.opacity, [50, 0.5], 4096);
  assert.equal(index, 1);
  assert.ok(sorted(points));
  assert.equal(T.insertSorted<P.OpacityPoint>(tf.opacity, [300, 0.5], 4096).index, 3);
  const full = T.insertSorted<P.OpacityPoint>(tf.opacity, [50, 0.5], 3);
  assert.equal(full.index, -1);
  assert.equal(full.points, tf.opacity);
});

test("the last point is never removed", () => {
  assert.equal(T.removePoint(tf.opacity, 1).length, 2);
  assert.deepEqual(T.removePoint([[3, 0.5]], 0), [[3, 0.5]]);
  assert.equal(T.removePoint(tf.opacity, 7), tf.opacity);
});

test("interpolation is piecewise linear and constant past the ends", () => {
  assert.equal(T.interpolate(tf.opacity, -10, 1), 0);
  assert.equal(T.interpolate(tf.opacity, 1000, 1), 0.8);
  assert.ok(Math.abs(T.interpolate(tf.opacity, 50, 1) - 0.1) < 1e-12);
  assert.deepEqual(T.colourAt(tf.colour, 64), [0.5, 0.5, 1]);
  // Two points at one value make a step.
  assert.equal(T.interpolate([[0, 0], [10, 0], [10, 1], [20, 1]], 10, 1), 0);
  assert.equal(T.interpolate([[0, 0], [10, 0], [10, 1], [20, 1]], 10.001, 1), 1);
});

test("normalized presets map onto the field's range", () => {
  const preset: T.PresetFile = { domain: "normalized", colour: [[0, 0, 0, 0], [1, 1, 1, 1]], opacity: [[0, 0], [0.5, 0.25], [1, 0.6]] };
  const state = T.presetInDataDomain("rbc", preset, [10, 110], 0.5);
  assert.deepEqual(state.opacity, [[10, 0], [60, 0.25], [110, 0.6]]);
  assert.equal(state.domain, "data");
  assert.equal(state.dt_ref, 0.5);
  assert.equal(validateClientMessage(P.transferFunction(state)), null);
});

test("the editor range holds the field's range and every point", () => {
  assert.deepEqual(T.editorRange([0, 100], tf), [0, 255]);
  assert.deepEqual(T.editorRange(null, { ...tf, colour: [[5, 0, 0, 0]], opacity: [[5, 0]] }), [5, 6]);
});

test("colours convert to and from hex", () => {
  assert.equal(T.toHex([1, 0.5, 0]), "#ff8000");
  assert.deepEqual(T.fromHex("#ff0080").map((v) => Math.round(v * 255)), [255, 0, 128]);
  assert.throws(() => T.fromHex("red"), /not a colour/);
});

test("random edits always give a message the schema accepts", () => {
  // A fixed-seed linear congruential generator: the same edits every run.
  let seed = 12345;
  const random = () => ((seed = (seed * 1103515245 + 12345) % 2147483648) / 2147483648);
  let state = structuredClone(tf);
  for (let i = 0; i < 500; i++) {
    const r = random();
    if (r < 0.3) state.opacity = T.moveOpacityPoint(state.opacity, Math.floor(random() * state.opacity.length), random() * 300 - 20, random() * 1.2 - 0.1, range);
    else if (r < 0.5) state.opacity = T.insertSorted<P.OpacityPoint>(state.opacity, [random() * 255, random()], 64).points;
    else if (r < 0.6) state.opacity = T.removePoint(state.opacity, Math.floor(random() * state.opacity.length));
    else if (r < 0.75) state.colour = T.moveColourPoint(state.colour, Math.floor(random() * state.colour.length), random() * 300 - 20, range);
    else if (r < 0.85) state.colour = T.setColour(state.colour, Math.floor(random() * state.colour.length), [random() * 1.4 - 0.2, random(), random()]);
    else if (r < 0.95) state.colour = T.insertSorted<P.ColourPoint>(state.colour, [random() * 255, random(), random(), random()], 64).points;
    else state.colour = T.removePoint(state.colour, Math.floor(random() * state.colour.length));
    assert.ok(sorted(state.opacity) && sorted(state.colour));
    assert.equal(validateClientMessage(P.transferFunction(state)), null, JSON.stringify(state));
  }
});

test("reconnection backs off exponentially up to its bound", () => {
  assert.equal(reconnectDelay(0), RECONNECT_FIRST_MS);
  assert.equal(reconnectDelay(1), 2 * RECONNECT_FIRST_MS);
  assert.equal(reconnectDelay(100), RECONNECT_MAX_MS);
  for (let i = 1; i < 40; i++) assert.ok(reconnectDelay(i) >= reconnectDelay(i - 1));
});
