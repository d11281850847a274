// Orbit maths: the camera round-trips, orbiting keeps the distance and never reaches the pole,
// panning moves eye and target together across the view, zoom stays in its bounds, and the
// throttle sends the newest value once per frame.
import assert from "node:assert/strict";
import { test } from "node:test";
import * as C from "../../src/camera.js";
import type { CameraState, Vec3 } from "../../src/protocol.js";
import { validateClientMessage } from "./schema.js";
import * as P from "../../src/protocol.js";

const base: CameraState = { eye: [40, -60, 90], target: [10, 5, 7], up: [0, 0, 1], projection: "perspective",
                            fov_y_deg: 30, ortho_height: 1, near: 0.5, far: 500 };
const close = (a: number, b: number, eps = 1e-9) => assert.ok(Math.abs(a - b) <= eps * Math.max(1, Math.abs(b)), `${a} vs ${b}`);
const closeVec = (a: Vec3, b: Vec3, eps = 1e-9) => a.forEach((v, i) => close(v, b[i], eps));

// A fixed set of cameras, including up vectors along each axis and an oblique one.
const cameras: CameraState[] = [
  base,
  { ...base, up: [0, 1, 0], eye: [3, 4, 50] },
  { ...base, up: [1, 0, 0], eye: [5, 90, -20] },
  { ...base, up: [0.3, -0.2, 0.93], eye: [-70, 20, 15] },
];

test("a camera round-trips through the orbit", () => {
  for (const camera of cameras) {
    const back = C.cameraOf(C.orbitFromCamera(camera));
    closeVec(back.eye, camera.eye, 1e-9);
    closeVec(back.target, camera.target);
    closeVec(back.up, C.normalize(camera.up));
    assert.equal(back.far, camera.far);
  }
});

test("orbiting keeps target and distance, and up never parallels the view", () => {
  for (const camera of cameras) {
    let o = C.orbitFromCamera(camera);
    const distance = o.distance;
    for (let i = 0; i < 200; i++) {
      o = C.rotate(o, 37 * Math.sin(i), 53 * Math.cos(i * 1.7));
      const c = C.cameraOf(o);
      closeVec(c.target, camera.target);
      close(C.length(C.sub(c.eye, c.target)), distance, 1e-9);
      const view = C.normalize(C.sub(c.target, c.eye));
      // |cos| of the angle between up and view: at most cos(POLE_MARGIN).
      assert.ok(Math.abs(C.dot(view, c.up)) <= Math.cos(C.POLE_MARGIN) + 1e-12);
      assert.equal(validateClientMessage(P.camera(c)), null);
    }
    // Straight up, far past the pole, stops at the margin.
    const top = C.rotate(o, 0, 1e6);
    close(top.elevation, Math.PI / 2 - C.POLE_MARGIN);
  }
});

test("a horizontal drag turns about the up axis only", () => {
  const o = C.orbitFromCamera(base);
  const turned = C.rotate(o, 100, 0, 0.01);
  close(turned.elevation, o.elevation);
  close(C.dot(C.sub(C.eyeOf(turned), o.target), o.pole), C.dot(C.sub(C.eyeOf(o), o.target), o.pole));
  const eyeA = C.sub(C.eyeOf(o), o.target), eyeB = C.sub(C.eyeOf(turned), o.target);
  const flat = (v: Vec3) => C.sub(v, C.scale(o.pole, C.dot(v, o.pole)));
  close(Math.acos(C.dot(C.normalize(flat(eyeA)), C.normalize(flat(eyeB)))), 1.0, 1e-9);
});

test("panning moves eye and target by the same vector, perpendicular to the view", () => {
  const o = C.orbitFromCamera(base);
  const moved = C.pan(o, 30, -12, 600);
  const shiftTarget = C.sub(moved.target, o.target);
  const shiftEye = C.sub(C.eyeOf(moved), C.eyeOf(o));
  closeVec(shiftEye, shiftTarget, 1e-9);
  const view = C.normalize(C.sub(o.target, C.eyeOf(o)));
  close(C.dot(shiftTarget, view), 0, 1e-9);
  // One pixel at the target is (view height at the target) / (pixels): 42 pixels in all.
  close(C.length(shiftTarget), Math.hypot(30, 12) * C.worldPerPixel(o, 600), 1e-9);
  close(C.worldPerPixel(o, 600), (2 * o.distance * Math.tan((15 * Math.PI) / 180)) / 600);
});

test("zoom scales the distance within its bounds, and orthographic views zoom their height", () => {
  const o = C.orbitFromCamera(base);
  close(C.zoom(o, 0.5).distance, o.distance * 0.5);
  close(C.zoom(o, 1e-9).distance, o.distance * C.MIN_ZOOM);
  close(C.zoom(o, 1e9).distance, o.distance * C.MAX_ZOOM);
  assert.equal(C.zoom(o, Number.NaN), o);
  assert.equal(C.zoom(o, -2), o);
  // Zooming out moves the far plane along so the volume is not clipped.
  const far = C.cameraOf(C.zoom(o, 10));
  assert.ok(far.far > C.length(C.sub(far.eye, far.target)));
  const ortho = C.orbitFromCamera({ ...base, projection: "orthographic", ortho_height: 40 });
  const zoomed = C.zoom(ortho, 0.5);
  close(zoomed.orthoHeight, 20);
  close(zoomed.distance, ortho.distance);
  close(C.worldPerPixel(zoomed, 400), 20 / 400);
});

test("wheel and pinch factors: wheel down and fingers closing move away", () => {
  assert.ok(C.wheelZoomFactor(100) > 1 && C.wheelZoomFactor(-100) < 1);
  close(C.wheelZoomFactor(100) * C.wheelZoomFactor(-100), 1);
  close(C.wheelZoomFactor(1e6), C.wheelZoomFactor(500), 1e-12);
  close(C.pinchZoomFactor(100, 200), 0.5);
  assert.equal(C.pinchZoomFactor(0, 100), 1);
});

test("the frame throttle sends once per frame, the newest value", () => {
  const sent: number[] = [];
  const frames: (() => void)[] = [];
  const throttle = new C.FrameThrottle<number>((v) => sent.push(v), (cb) => frames.push(cb));
  for (let i = 1; i <= 10; i++) throttle.push(i);
  assert.equal(frames.length, 1, "one frame requested for ten pushes");
  assert.deepEqual(sent, []);
  frames.shift()!();
  assert.deepEqual(sent, [10]);
  throttle.push(11);
  throttle.flush();
  assert.deepEqual(sent, [10, 11], "flush sends at once");
  frames.shift()!();
  assert.deepEqual(sent, [10, 11], "the frame after a flush sends nothing twice");
  assert.equal(throttle.hasPending, false);
});
