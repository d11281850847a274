// Transfer-function editing as pure functions over the protocol's point lists (README 5.6): the
// lists stay sorted by value, within the editor's value range, with at least one point each, so
// every edit yields a message the server accepts.
import type { ColourPoint, OpacityPoint, TransferFunctionState } from "./protocol.js";

export type Range = [number, number];

export interface PresetFile {
  domain?: "data" | "normalized";
  dt_ref?: number;
  colour: ColourPoint[];
  opacity: OpacityPoint[];
}

const clamp = (v: number, lo: number, hi: number) => Math.min(hi, Math.max(lo, v));

function neighbourBounds(values: number[], index: number, range: Range): Range {
  const lo = index > 0 ? values[index - 1] : range[0];
  const hi = index < values.length - 1 ? values[index + 1] : range[1];
  return [lo, hi];
}

/** Moves one opacity point; it cannot pass its neighbours, so the order never changes. */
export function moveOpacityPoint(points: OpacityPoint[], index: number, value: number, alpha: number, range: Range): OpacityPoint[] {
  const [lo, hi] = neighbourBounds(points.map((p) => p[0]), index, range);
  return points.map((p, i) => (i === index ? [clamp(value, lo, hi), clamp(alpha, 0, 1)] : [p[0], p[1]]));
}

export function moveColourPoint(points: ColourPoint[], index: number, value: number, range: Range): ColourPoint[] {
  const [lo, hi] = neighbourBounds(points.map((p) => p[0]), index, range);
  return points.map((p, i) => (i === index ? [clamp(value, lo, hi), p[1], p[2], p[3]] : [...p] as ColourPoint));
}

export function setColour(points: ColourPoint[], index: number, rgb: [number, number, number]): ColourPoint[] {
  return points.map((p, i) => (i === index ? [p[0], clamp(rgb[0], 0, 1), clamp(rgb[1], 0, 1), clamp(rgb[2], 0, 1)] : [...p] as ColourPoint));
}

/** Inserts in value order and returns the new list with the new point's index. */
export function insertSorted<P extends number[]>(points: P[], point: P, limit: number): { points: P[]; index: number } {
  if (points.length >= limit) return { points, index: -1 };
  let index = points.findIndex((p) => p[0] > point[0]);
  if (index < 0) index = points.length;
  return { points: [...points.slice(0, index), point, ...points.slice(index)], index };
}

/** Removes a point unless it is the last one (the protocol needs at least one). */
export function removePoint<P>(points: P[], index: number): P[] {
  if (points.length <= 1 || index < 0 || index >= points.length) return points;
  return points.filter((_, i) => i !== index);
}

/** Piecewise-linear interpolation of a sorted point list, constant beyond its ends. */
export function interpolate(points: number[][], value: number, channel: number): number {
  if (points.length === 0) return 0;
  if (value <= points[0][0]) return points[0][channel];
  for (let i = 1; i < points.length; i++) {
    const a = points[i - 1], b = points[i];
    if (value <= b[0]) {
      const span = b[0] - a[0];
      const t = span > 0 ? (value - a[0]) / span : 1;
      return a[channel] + t * (b[channel] - a[channel]);
    }
  }
  return points[points.length - 1][channel];
}

export function colourAt(points: ColourPoint[], value: number): [number, number, number] {
  return [interpolate(points, value, 1), interpolate(points, value, 2), interpolate(points, value, 3)];
}

/** A preset's points in the data domain of a field with this range, for editing. */
export function presetInDataDomain(field: string, preset: PresetFile, range: Range, dtRef: number): TransferFunctionState {
  const map = preset.domain === "normalized" ? (v: number) => range[0] + v * (range[1] - range[0]) : (v: number) => v;
  return {
    field, dt_ref: preset.dt_ref ?? dtRef, domain: "data",
    colour: preset.colour.map((p) => [map(p[0]), p[1], p[2], p[3]]),
    opacity: preset.opacity.map((p) => [map(p[0]), p[1]]),
  };
}

/** The value range an editor shows: the field's range, widened to hold every point. */
export function editorRange(fieldRange: Range | null, tf: TransferFunctionState): Range {
  const values = [...tf.colour.map((p) => p[0]), ...tf.opacity.map((p) => p[0])];
  let lo = fieldRange ? fieldRange[0] : Math.min(...values);
  let hi = fieldRange ? fieldRange[1] : Math.max(...values);
  lo = Math.min(lo, ...values);
  hi = Math.max(hi, ...values);
  if (!(hi > lo)) hi = lo + 1;
  return [lo, hi];
}

export function toHex(rgb: [number, number, number]): string {
  return "#" + rgb.map((c) => Math.round(clamp(c, 0, 1) * 255).toString(16).padStart(2, "0")).join("");
}

export function fromHex(hex: string): [number, number, number] {
  const m = /^#?([0-9a-f]{2})([0-9a-f]{2})([0-9a-f]{2})$/i.exec(hex);
  if (!m) throw new RangeError(`not a colour: ${hex}`);
  return [parseInt(m[1], 16) / 255, parseInt(m[2], 16) / 255, parseInt(m[3], 16) / 255];
}
