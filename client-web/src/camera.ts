// Orbit camera maths, free of the DOM so that it can be tested under node. The orbit is spherical
// coordinates around `target` in a basis whose pole is the up vector the server framed the
// dataset with: dragging never rolls the view, and elevation stops short of the pole, where the
// server would reject the camera (up parallel to the view direction, README 5.4).
import type { CameraState, Vec3 } from "./protocol.js";

export const add = (a: Vec3, b: Vec3): Vec3 => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
export const sub = (a: Vec3, b: Vec3): Vec3 => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const scale = (a: Vec3, s: number): Vec3 => [a[0] * s, a[1] * s, a[2] * s];
export const dot = (a: Vec3, b: Vec3): number => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a: Vec3, b: Vec3): Vec3 => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
export const length = (a: Vec3): number => Math.hypot(a[0], a[1], a[2]);
export function normalize(a: Vec3): Vec3 {
  const l = length(a);
  if (!(l > 0)) throw new RangeError("cannot normalize a zero vector");
  return scale(a, 1 / l);
}

/** Elevation stays this far (radians) from the poles so that up is never parallel to the view. */
export const POLE_MARGIN = 0.02;
/** Zoom is bounded relative to the framing distance: closer than this, or farther. */
export const MIN_ZOOM = 0.02;
export const MAX_ZOOM = 50;

export interface Orbit {
  target: Vec3;
  distance: number;
  azimuth: number;
  elevation: number;
  /** The orbit's pole (unit) and two unit axes spanning its equator. */
  pole: Vec3; axisX: Vec3; axisY: Vec3;
  projection: CameraState["projection"];
  fovYDeg: number; orthoHeight: number; near: number; far: number;
  /** The distance the server framed the dataset at: zoom bounds and far plane follow it. */
  homeDistance: number;
  homeOrthoHeight: number;
}

export function orbitFromCamera(camera: CameraState): Orbit {
  const pole = normalize(camera.up);
  // Any axis not parallel to the pole seeds the equator basis.
  const seed: Vec3 = Math.abs(pole[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
  const axisY = normalize(cross(pole, seed));
  const axisX = cross(axisY, pole);
  const offset = sub(camera.eye, camera.target);
  const distance = length(offset);
  if (!(distance > 0)) throw new RangeError("camera: eye equals target");
  const limit = Math.PI / 2 - POLE_MARGIN;
  const elevation = Math.max(-limit, Math.min(limit, Math.asin(Math.max(-1, Math.min(1, dot(offset, pole) / distance)))));
  return {
    target: [...camera.target], distance, azimuth: Math.atan2(dot(offset, axisY), dot(offset, axisX)), elevation,
    pole, axisX, axisY, projection: camera.projection, fovYDeg: camera.fov_y_deg, orthoHeight: camera.ortho_height,
    near: camera.near, far: camera.far, homeDistance: distance, homeOrthoHeight: camera.ortho_height,
  };
}

export function eyeOf(o: Orbit): Vec3 {
  const ce = Math.cos(o.elevation);
  const direction = add(add(scale(o.axisX, ce * Math.cos(o.azimuth)), scale(o.axisY, ce * Math.sin(o.azimuth))),
                        scale(o.pole, Math.sin(o.elevation)));
  return add(o.target, scale(direction, o.distance));
}

export function cameraOf(o: Orbit): CameraState {
  // The framing far plane was chosen for the home distance; zooming out moves it along so the
  // volume is not clipped away.
  const far = Math.min(1e15, Math.max(o.far, o.far + (o.distance - o.homeDistance)));
  return {
    eye: eyeOf(o), target: [...o.target], up: [...o.pole], projection: o.projection,
    fov_y_deg: o.fovYDeg, ortho_height: o.orthoHeight, near: o.near, far,
  };
}

/** Rotates by pixel deltas; `radiansPerPixel` sets the speed. Dragging right turns the scene right. */
export function rotate(o: Orbit, dxPixels: number, dyPixels: number, radiansPerPixel = 0.01): Orbit {
  const limit = Math.PI / 2 - POLE_MARGIN;
  const azimuth = wrapAngle(o.azimuth - dxPixels * radiansPerPixel);
  const elevation = Math.max(-limit, Math.min(limit, o.elevation + dyPixels * radiansPerPixel));
  return { ...o, azimuth, elevation };
}

/** World size of one pixel at the target, for a viewport `heightPixels` tall. */
export function worldPerPixel(o: Orbit, heightPixels: number): number {
  const viewHeight = o.projection === "orthographic" ? o.orthoHeight
                                                     : 2 * o.distance * Math.tan((o.fovYDeg * Math.PI) / 360);
  return viewHeight / Math.max(1, heightPixels);
}

/** Moves target and eye together so that the point under the cursor follows it. */
export function pan(o: Orbit, dxPixels: number, dyPixels: number, heightPixels: number): Orbit {
  const eye = eyeOf(o);
  const forward = normalize(sub(o.target, eye));
  const right = normalize(cross(forward, o.pole));
  const up = cross(right, forward);
  const s = worldPerPixel(o, heightPixels);
  const shift = add(scale(right, -dxPixels * s), scale(up, dyPixels * s));
  return { ...o, target: add(o.target, shift) };
}

/** factor > 1 moves away. Orthographic views zoom by their view height instead. */
export function zoom(o: Orbit, factor: number): Orbit {
  if (!(factor > 0) || !Number.isFinite(factor)) return o;
  if (o.projection === "orthographic") {
    const height = Math.min(o.homeOrthoHeight * MAX_ZOOM, Math.max(o.homeOrthoHeight * MIN_ZOOM, o.orthoHeight * factor));
    return { ...o, orthoHeight: Math.min(1e15, height) };
  }
  const distance = Math.min(o.homeDistance * MAX_ZOOM, Math.max(o.homeDistance * MIN_ZOOM, o.distance * factor));
  return { ...o, distance };
}

/** Wheel delta (pixels, as browsers report in DOM_DELTA_PIXEL mode) to a zoom factor. */
export function wheelZoomFactor(deltaY: number): number {
  return Math.exp(Math.max(-500, Math.min(500, deltaY)) * 0.0015);
}

/** Two-finger pinch: the fingers moving apart (distance grows) zooms in. */
export function pinchZoomFactor(previousSpan: number, span: number): number {
  return span > 0 && previousSpan > 0 ? previousSpan / span : 1;
}

function wrapAngle(a: number): number {
  const turn = 2 * Math.PI;
  return ((((a + Math.PI) % turn) + turn) % turn) - Math.PI;
}

/**
 * Sends at most one message per animation frame, the newest: a drag produces many pointer events
 * between two frames and only the last view matters (README 8: the newest camera wins anyway,
 * this keeps the socket and the server's rate limit free).
 */
export class FrameThrottle<T> {
  private pending: T | undefined;
  private scheduled = false;
  constructor(private readonly send: (value: T) => void,
              private readonly schedule: (callback: () => void) => void = (cb) => requestAnimationFrame(() => cb())) {}

  push(value: T): void {
    this.pending = value;
    if (this.scheduled) return;
    this.scheduled = true;
    this.schedule(() => this.flush());
  }

  /** Sends the pending value now (e.g. on pointer up, so the final view is never lost). */
  flush(): void {
    this.scheduled = false;
    if (this.pending === undefined) return;
    const value = this.pending;
    this.pending = undefined;
    this.send(value);
  }

  get hasPending(): boolean { return this.pending !== undefined; }
}
