// One transfer-function editor per field: the field's histogram (log counts) under the opacity
// curve, whose points drag; a colour bar whose stops drag and take a colour from the picker;
// presets. Every edit is sent live (throttled by the caller to one message per frame).
import type { ColourPoint, Histogram, OpacityPoint, TransferFunctionState } from "../protocol.js";
import { colourAt, editorRange, fromHex, insertSorted, interpolate, moveColourPoint, moveOpacityPoint,
         type PresetFile, presetInDataDomain, type Range, removePoint, setColour, toHex } from "../tf-model.js";
import { el } from "./dom.js";

const WIDTH = 300, CURVE_HEIGHT = 110, BAR_HEIGHT = 18, GAP = 4, HIT_RADIUS = 7;

export interface TfEditorEvents {
  onEdit(tf: TransferFunctionState): void;
  onPreset(field: string, preset: string): void;
}

export class TfEditor {
  readonly element: HTMLElement;
  private readonly canvas: HTMLCanvasElement;
  private readonly colourInput: HTMLInputElement;
  private readonly note: HTMLElement;
  private tf: TransferFunctionState;
  private range: Range;
  private histogram: Histogram | null = null;
  private selectedColour = 0;
  private drag: { kind: "opacity" | "colour"; index: number } | null = null;

  constructor(tf: TransferFunctionState, private readonly fieldRange: Range | null, private readonly limit: number,
              private readonly presets: Record<string, PresetFile>, private readonly events: TfEditorEvents) {
    this.tf = tf;
    this.range = editorRange(fieldRange, tf);
    this.canvas = el("canvas", { className: "tf-canvas", width: WIDTH, height: CURVE_HEIGHT + GAP + BAR_HEIGHT });
    this.canvas.dataset.field = tf.field;
    this.colourInput = el("input", { type: "color", title: "colour of the selected stop" });
    this.colourInput.addEventListener("input", () => {
      this.tf = { ...this.tf, colour: setColour(this.tf.colour, this.selectedColour, fromHex(this.colourInput.value)) };
      this.changed();
    });
    const presetSelect = el("select", { title: "preset" }, el("option", { value: "", textContent: "preset…" }),
      ...Object.keys(presets).sort().map((name) => el("option", { value: name, textContent: name })));
    presetSelect.addEventListener("change", () => {
      const name = presetSelect.value;
      presetSelect.value = "";
      const preset = this.presets[name];
      if (!preset) return;
      // The server maps a normalized preset onto the field's range, not onto what the editor shows.
      this.setState(presetInDataDomain(this.tf.field, preset, this.fieldRange ?? this.range, this.tf.dt_ref));
      this.events.onPreset(this.tf.field, name);
    });
    const removeStop = el("button", { type: "button", textContent: "remove stop", title: "remove the selected colour stop" });
    removeStop.addEventListener("click", () => {
      this.tf = { ...this.tf, colour: removePoint(this.tf.colour, this.selectedColour) };
      this.selectedColour = Math.min(this.selectedColour, this.tf.colour.length - 1);
      this.changed();
    });
    this.note = el("div", { className: "note" });
    this.element = el("div", { className: "tf-editor" },
      el("div", { className: "tf-title", textContent: tf.field }),
      this.canvas,
      el("div", { className: "row" }, this.colourInput, removeStop, presetSelect),
      el("div", { className: "hint", textContent: "drag points; click empty space to add, right-click to remove" }),
      this.note);
    this.attach();
    this.syncColourInput();
    this.draw();
  }

  get field(): string { return this.tf.field; }
  get state(): TransferFunctionState { return this.tf; }

  setState(tf: TransferFunctionState): void {
    this.tf = tf;
    this.range = editorRange(this.fieldRange, tf);
    this.selectedColour = Math.min(this.selectedColour, tf.colour.length - 1);
    this.syncColourInput();
    this.draw();
  }

  setHistogram(histogram: Histogram): void {
    this.histogram = histogram;
    this.note.textContent = `histogram of step ${histogram.step}`;
    this.draw();
  }

  setHistogramUnavailable(reason: string): void {
    if (!this.histogram) this.note.textContent = `no histogram: ${reason}`;
  }

  private changed(): void {
    this.syncColourInput();
    this.draw();
    this.events.onEdit(this.tf);
  }

  private syncColourInput(): void {
    const p = this.tf.colour[this.selectedColour];
    if (p) this.colourInput.value = toHex([p[1], p[2], p[3]]);
  }

  private x(value: number): number { return ((value - this.range[0]) / (this.range[1] - this.range[0])) * WIDTH; }
  private value(x: number): number { return this.range[0] + (Math.min(WIDTH, Math.max(0, x)) / WIDTH) * (this.range[1] - this.range[0]); }
  private y(alpha: number): number { return CURVE_HEIGHT - alpha * (CURVE_HEIGHT - 4) - 2; }
  private alpha(y: number): number { return (CURVE_HEIGHT - 2 - y) / (CURVE_HEIGHT - 4); }

  private local(e: PointerEvent | MouseEvent): { x: number; y: number } {
    const r = this.canvas.getBoundingClientRect();
    return { x: ((e.clientX - r.left) / r.width) * this.canvas.width, y: ((e.clientY - r.top) / r.height) * this.canvas.height };
  }

  private hit(p: { x: number; y: number }): { kind: "opacity" | "colour"; index: number } | null {
    if (p.y <= CURVE_HEIGHT) {
      let best = -1, bestDistance = HIT_RADIUS;
      this.tf.opacity.forEach((o, i) => {
        const d = Math.hypot(this.x(o[0]) - p.x, this.y(o[1]) - p.y);
        if (d <= bestDistance) { best = i; bestDistance = d; }
      });
      return best >= 0 ? { kind: "opacity", index: best } : null;
    }
    let best = -1, bestDistance = HIT_RADIUS;
    this.tf.colour.forEach((c, i) => {
      const d = Math.abs(this.x(c[0]) - p.x);
      if (d <= bestDistance) { best = i; bestDistance = d; }
    });
    return best >= 0 ? { kind: "colour", index: best } : null;
  }

  private attach(): void {
    this.canvas.addEventListener("contextmenu", (e) => {
      e.preventDefault();
      const h = this.hit(this.local(e));
      if (!h) return;
      if (h.kind === "opacity") this.tf = { ...this.tf, opacity: removePoint(this.tf.opacity, h.index) };
      else {
        this.tf = { ...this.tf, colour: removePoint(this.tf.colour, h.index) };
        this.selectedColour = Math.min(this.selectedColour, this.tf.colour.length - 1);
      }
      this.changed();
    });
    this.canvas.addEventListener("pointerdown", (e) => {
      if (e.button !== 0) return;
      const p = this.local(e);
      let h = this.hit(p);
      if (!h) {
        const value = this.value(p.x);
        if (p.y <= CURVE_HEIGHT) {
          const added = insertSorted<OpacityPoint>(this.tf.opacity, [value, Math.min(1, Math.max(0, this.alpha(p.y)))], this.limit);
          if (added.index < 0) return;
          this.tf = { ...this.tf, opacity: added.points };
          h = { kind: "opacity", index: added.index };
        } else {
          const rgb = colourAt(this.tf.colour, value);
          const added = insertSorted<ColourPoint>(this.tf.colour, [value, rgb[0], rgb[1], rgb[2]], this.limit);
          if (added.index < 0) return;
          this.tf = { ...this.tf, colour: added.points };
          h = { kind: "colour", index: added.index };
        }
        this.changed();
      }
      if (h.kind === "colour") {
        this.selectedColour = h.index;
        this.syncColourInput();
        this.draw();
      }
      this.drag = h;
      this.canvas.setPointerCapture(e.pointerId);
    });
    this.canvas.addEventListener("pointermove", (e) => {
      if (!this.drag) return;
      const p = this.local(e);
      if (this.drag.kind === "opacity")
        this.tf = { ...this.tf, opacity: moveOpacityPoint(this.tf.opacity, this.drag.index, this.value(p.x), this.alpha(p.y), this.range) };
      else this.tf = { ...this.tf, colour: moveColourPoint(this.tf.colour, this.drag.index, this.value(p.x), this.range) };
      this.changed();
    });
    const end = () => { this.drag = null; };
    this.canvas.addEventListener("pointerup", end);
    this.canvas.addEventListener("pointercancel", end);
  }

  private draw(): void {
    const g = this.canvas.getContext("2d");
    if (!g) return;
    g.clearRect(0, 0, this.canvas.width, this.canvas.height);
    g.fillStyle = "#15181d";
    g.fillRect(0, 0, WIDTH, CURVE_HEIGHT);
    // Histogram: log counts, since a few dominant bins (often the background) would flatten the rest.
    const h = this.histogram;
    if (h && h.bins.length > 0) {
      const peak = Math.log1p(Math.max(...h.bins));
      const binWidth = (h.range[1] - h.range[0]) / h.bins.length;
      g.fillStyle = "#3b4656";
      h.bins.forEach((count, i) => {
        const x0 = this.x(h.range[0] + i * binWidth), x1 = this.x(h.range[0] + (i + 1) * binWidth);
        const height = peak > 0 ? (Math.log1p(count) / peak) * (CURVE_HEIGHT - 4) : 0;
        g.fillRect(x0, CURVE_HEIGHT - height, Math.max(1, x1 - x0), height);
      });
    }
    // Opacity curve, filled with the colour map so both read together.
    const gradient = g.createLinearGradient(0, 0, WIDTH, 0);
    for (let i = 0; i <= 16; i++) {
      const rgb = colourAt(this.tf.colour, this.value((i / 16) * WIDTH));
      gradient.addColorStop(i / 16, toHex(rgb));
    }
    g.beginPath();
    g.moveTo(0, CURVE_HEIGHT);
    for (let x = 0; x <= WIDTH; x += 2) g.lineTo(x, this.y(interpolate(this.tf.opacity, this.value(x), 1)));
    g.lineTo(WIDTH, CURVE_HEIGHT);
    g.closePath();
    g.globalAlpha = 0.45;
    g.fillStyle = gradient;
    g.fill();
    g.globalAlpha = 1;
    g.strokeStyle = "#e8e8e8";
    g.lineWidth = 1.5;
    g.beginPath();
    for (let x = 0; x <= WIDTH; x += 2) {
      const y = this.y(interpolate(this.tf.opacity, this.value(x), 1));
      if (x === 0) g.moveTo(x, y); else g.lineTo(x, y);
    }
    g.stroke();
    g.fillStyle = "#ffffff";
    for (const [v, a] of this.tf.opacity) {
      g.beginPath();
      g.arc(this.x(v), this.y(a), 4, 0, 2 * Math.PI);
      g.fill();
    }
    // Colour bar and its stops.
    const barTop = CURVE_HEIGHT + GAP;
    g.fillStyle = gradient;
    g.fillRect(0, barTop, WIDTH, BAR_HEIGHT);
    this.tf.colour.forEach((c, i) => {
      const x = this.x(c[0]);
      g.fillStyle = toHex([c[1], c[2], c[3]]);
      g.strokeStyle = i === this.selectedColour ? "#ffffff" : "#000000";
      g.lineWidth = 2;
      g.fillRect(x - 4, barTop + 2, 8, BAR_HEIGHT - 4);
      g.strokeRect(x - 4, barTop + 2, 8, BAR_HEIGHT - 4);
    });
  }
}
