// Mouse, touch and keyboard input on the view, turned into orbit changes. Every change goes
// through `onChange`, which the application throttles to one camera message per animation frame.
import { type Orbit, pan, pinchZoomFactor, rotate, wheelZoomFactor, zoom } from "./camera.js";

export const KEY_ROTATE_PIXELS = 20;
export const KEY_PAN_PIXELS = 20;
export const KEY_ZOOM_FACTOR = 1.15;

export const SHORTCUTS: [string, string][] = [
  ["left drag / arrows", "orbit"],
  ["right drag, shift+drag / shift+arrows", "pan"],
  ["wheel, pinch / + -", "zoom"],
  ["r / Home", "reset the view"],
  ["space", "play / pause"],
  ["[ ]", "previous / next step"],
];

export interface ControlHost {
  orbit(): Orbit | null;
  home(): Orbit | null;
  viewHeight(): number;
  onChange(orbit: Orbit, final: boolean): void;
  togglePlay(): void;
  stepBy(delta: number): void;
}

export function attachControls(element: HTMLElement, host: ControlHost): void {
  const pointers = new Map<number, { x: number; y: number }>();
  let mode: "orbit" | "pan" | null = null;
  let pinchSpan = 0;

  const change = (f: (o: Orbit) => Orbit, final = false) => {
    const o = host.orbit();
    if (o) host.onChange(f(o), final);
  };

  element.addEventListener("contextmenu", (e) => e.preventDefault());
  element.addEventListener("pointerdown", (e) => {
    element.focus();
    element.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    if (pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      pinchSpan = Math.hypot(a.x - b.x, a.y - b.y);
      mode = null;
    } else {
      mode = e.button === 2 || e.shiftKey ? "pan" : "orbit";
    }
    e.preventDefault();
  });
  element.addEventListener("pointermove", (e) => {
    const previous = pointers.get(e.pointerId);
    if (!previous) return;
    const dx = e.clientX - previous.x, dy = e.clientY - previous.y;
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    if (pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      const span = Math.hypot(a.x - b.x, a.y - b.y);
      const factor = pinchZoomFactor(pinchSpan, span);
      pinchSpan = span;
      change((o) => zoom(o, factor));
    } else if (mode === "orbit") {
      change((o) => rotate(o, dx, dy));
    } else if (mode === "pan") {
      change((o) => pan(o, dx, dy, host.viewHeight()));
    }
  });
  const end = (e: PointerEvent) => {
    if (!pointers.delete(e.pointerId)) return;
    if (pointers.size === 0 && mode) change((o) => o, true);
    mode = pointers.size === 1 ? "orbit" : null;
  };
  element.addEventListener("pointerup", end);
  element.addEventListener("pointercancel", end);
  element.addEventListener("wheel", (e) => {
    e.preventDefault();
    // DOM_DELTA_LINE (Firefox) reports lines; a line is about 16 pixels.
    const pixels = e.deltaMode === 1 ? e.deltaY * 16 : e.deltaY;
    change((o) => zoom(o, wheelZoomFactor(pixels)));
  }, { passive: false });

  element.addEventListener("keydown", (e) => {
    const k = e.key;
    if (k === "ArrowLeft" || k === "ArrowRight" || k === "ArrowUp" || k === "ArrowDown") {
      const dx = k === "ArrowLeft" ? -1 : k === "ArrowRight" ? 1 : 0;
      const dy = k === "ArrowUp" ? -1 : k === "ArrowDown" ? 1 : 0;
      if (e.shiftKey) change((o) => pan(o, dx * KEY_PAN_PIXELS, dy * KEY_PAN_PIXELS, host.viewHeight()), true);
      else change((o) => rotate(o, dx * KEY_ROTATE_PIXELS, dy * KEY_ROTATE_PIXELS), true);
    } else if (k === "+" || k === "=") {
      change((o) => zoom(o, 1 / KEY_ZOOM_FACTOR), true);
    } else if (k === "-" || k === "_") {
      change((o) => zoom(o, KEY_ZOOM_FACTOR), true);
    } else if (k === "r" || k === "R" || k === "Home") {
      const home = host.home();
      if (home) host.onChange(home, true);
    } else if (k === " ") {
      host.togglePlay();
    } else if (k === "[" || k === "]") {
      host.stepBy(k === "[" ? -1 : 1);
    } else {
      return;
    }
    e.preventDefault();
  });
}
