// What the page and the server say to each other, seen from the test: every WebSocket message of a
// page goes through a playwright route that records it (the binary frames with their parsed
// headers), so a test can ask which request a frame answers and render that request offline.
//
// APBR_E2E_BLANK_FRAMES=1 replaces the image of every frame the page receives with a
// background-only PNG of the same size (the header says codec "png"): the check that each test's
// pixel assertions have power. Every frame-comparing test must fail under it. With
// APBR_E2E_BLANK_FRAMES=later, a page's frames are blanked only after its first still frame, so
// that the checks after each test's opening view are shown to fail on their own.
import assert from "node:assert/strict";
import { mkdtempSync, readFileSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import type { BrowserContext, Page } from "playwright-core";
import { decodePng, solidPng } from "./png.js";
import { apbrTool, removeDir, run, WAIT_MS } from "./support.js";

/** server/include/apbr/server/frame_encoding.hpp kFrameBackground: frames are composited over it. */
export const FRAME_BACKGROUND = [0.08, 0.08, 0.1] as const;
/** The background as the server's 8-bit frames hold it (std::lround of 255 x each). */
export const BACKGROUND_RGB8 = FRAME_BACKGROUND.map((c) => Math.round(c * 255));

const blankFrames = process.env.APBR_E2E_BLANK_FRAMES ?? "";
if (!["", "0", "1", "later"].includes(blankFrames)) throw new Error(`APBR_E2E_BLANK_FRAMES: expected 1 or later, got '${blankFrames}'`);

export interface FrameHeader {
  frame: number; request_id: unknown; step: number; renderer: "opbr" | "ipbr"; ensembles: number;
  width: number; height: number; codec: "png" | "jpeg"; still: boolean; image_bytes: number;
  render_ms: number; encode_ms: number;
}
export interface WireFrame { header: FrameHeader; image: Buffer; }
type Message = Record<string, unknown> & { type: string };
type WireEvent = { from: "page"; message: Message; at: number } | { from: "server"; message: Message } | { from: "server"; frame: WireFrame };

function parseFrame(buffer: Buffer): WireFrame {
  const headerLength = buffer.readUInt32LE(0);
  const header = JSON.parse(buffer.toString("utf8", 4, 4 + headerLength)) as FrameHeader;
  return { header, image: buffer.subarray(4 + headerLength) };
}

function serializeFrame(header: FrameHeader, image: Buffer): Buffer {
  const json = Buffer.from(JSON.stringify(header), "utf8");
  const length = Buffer.alloc(4);
  length.writeUInt32LE(json.length, 0);
  return Buffer.concat([length, json, image]);
}

/** The messages of one page, in the order they passed, across reconnects. */
export class Wire {
  readonly events: WireEvent[] = [];
  /** Each dataset's fields in store order (the order `apbr render --tf` takes), from `datasets`. */
  private readonly datasetFields = new Map<string, string[]>();

  get frames(): WireFrame[] {
    return this.events.flatMap((e) => ("frame" in e ? [e.frame] : []));
  }

  /**
   * The frames since the newest `opened`, none while a newer `welcome` (a reconnection) has no
   * `opened` yet: a frame of an earlier connection or dataset answers nothing the page asks now,
   * even where its request id is the newest (ids go on across connections).
   */
  framesOfThisSession(): WireFrame[] {
    let opened = -1, welcome = -1;
    this.events.forEach((e, i) => {
      if (e.from === "server" && "message" in e && e.message.type === "opened") opened = i;
      if (e.from === "server" && "message" in e && e.message.type === "welcome") welcome = i;
    });
    if (opened < 0 || welcome > opened) return [];
    return this.events.slice(opened + 1).flatMap((e) => ("frame" in e ? [e.frame] : []));
  }

  sentByPage(type: string): Message[] {
    return this.events.flatMap((e) => (e.from === "page" && e.message.type === type ? [e.message] : []));
  }

  fromServer(type: string): Message[] {
    return this.events.flatMap((e) => (e.from === "server" && "message" in e && e.message.type === type ? [e.message] : []));
  }

  notePage(data: string | Buffer): void {
    if (typeof data === "string") this.events.push({ from: "page", message: JSON.parse(data) as Message, at: Date.now() });
  }

  /** Records a server message and returns what the page is given instead (the same, unless blank). */
  noteServer(data: string | Buffer): string | Buffer {
    if (typeof data === "string") {
      this.events.push({ from: "server", message: JSON.parse(data) as Message });
      return data;
    }
    let frame = parseFrame(data);
    if (blankFrames === "1" || (blankFrames === "later" && this.frames.some((f) => f.header.still))) {
      const image = solidPng(frame.header.width, frame.header.height, BACKGROUND_RGB8);
      frame = { header: { ...frame.header, codec: "png", image_bytes: image.length }, image };
      data = serializeFrame(frame.header, image);
    }
    this.events.push({ from: "server", frame });
    return data;
  }

  /**
   * The id of the newest message whose effect a frame must show (protocol/README.md 3), and when
   * the page sent it.
   */
  lastChange(): { id: number; at: number } {
    let change = { id: 0, at: 0 };
    for (const e of this.events)
      if (e.from === "page" && ["open", "camera", "time", "transfer_function", "render", "resize"].includes(e.message.type) &&
          typeof e.message.id === "number" && e.message.id > change.id) change = { id: e.message.id, at: e.at };
    return change;
  }

  /**
   * Whether every view change the page sent after request `id` is a camera equal to the one in
   * effect at `id` (the throttle's flush at the end of a drag or a wheel turn repeats the last
   * camera sent): the server renders nothing for those, so the frame answering `id` is the
   * answer to them too.
   */
  onlyRepeatsAfter(id: number): boolean {
    const cameraJson = (m: Message) => { const { id: _i, ...rest } = m; return JSON.stringify(rest); };
    let current: string | null = null;
    let repeats = true, later = false;
    for (const e of this.events) {
      if (e.from !== "page" || !["open", "camera", "time", "transfer_function", "render", "resize"].includes(e.message.type)) continue;
      const messageId = typeof e.message.id === "number" ? e.message.id : 0;
      if (messageId <= id) {
        if (e.message.type === "camera") current = cameraJson(e.message);
        continue;
      }
      later = true;
      if (e.message.type !== "camera" || current === null || cameraJson(e.message) !== current) repeats = false;
    }
    return later && repeats;
  }

  /**
   * The session's view as the wire says: the newest `opened` (camera, TFs, step), then each
   * camera, TF and time message the page sent after it. TFs named by preset keep the name.
   */
  view(): SessionView {
    let view: SessionView | null = null;
    for (const e of this.events) {
      if (!("message" in e)) continue;
      const m = e.message;
      if (e.from === "server" && m.type === "datasets") {
        view = null;
        (m as unknown as { list: { name: string; fields: { name: string }[] }[] }).list
          .forEach((d) => this.datasetFields.set(d.name, d.fields.map((f) => f.name)));
      } else if (e.from === "server" && m.type === "opened") {
        const o = m as unknown as { dataset: string; camera: Message; transfer_functions: Message[]; time: { step: number } };
        const fields = this.datasetFields.get(o.dataset) ?? o.transfer_functions.map((t) => t.field as string);
        view = { dataset: o.dataset, camera: o.camera, step: o.time.step, fields,
                 transferFunctions: new Map(o.transfer_functions.map((t) => [t.field as string, t])) };
      } else if (view && e.from === "page") {
        if (m.type === "camera") view.camera = m;
        else if (m.type === "transfer_function") view.transferFunctions.set(m.field as string, m);
        else if (m.type === "time" && typeof m.step === "number") view.step = m.step;
      }
    }
    assert.ok(view, "no dataset opened on this page's session");
    return view;
  }
}

export interface SessionView {
  dataset: string; camera: Message; step: number; fields: string[]; transferFunctions: Map<string, Message>;
}

export interface Viewer { page: Page; wire: Wire; close(): Promise<void>; }

/**
 * The render settings the pixel checks need, sent by the harness right after the page's `hello`
 * on every connection (render settings are accepted before `open` and survive it, so the
 * server's `opened` reports them to the page, whose panel then shows them): lossless frames, the
 * expected estimator (no noise on these volume-only scenes, so a tight bound), and one ensemble
 * as the target (the expected estimator meets any target with one).
 */
export const PIXEL_CHECK_SETTINGS = { type: "render", estimator: "expected", codec: "png", target_quality: { ensembles: 1 } };

/**
 * A new page of `context` at `url`, its WebSocket recorded (and, under the blank switch,
 * blanked), with `settings` sent to the server after each `hello` of the page.
 */
export async function openViewer(context: BrowserContext, url: string, settings: object = PIXEL_CHECK_SETTINGS): Promise<Viewer> {
  const page = await context.newPage();
  page.on("pageerror", (e) => console.error(`page error: ${e.message}`));
  const wire = new Wire();
  await page.routeWebSocket(/\/ws(\?|$)/, (ws) => {
    const server = ws.connectToServer();
    ws.onMessage((m) => {
      wire.notePage(m);
      server.send(m);
      if (typeof m === "string" && (JSON.parse(m) as Message).type === "hello") server.send(JSON.stringify(settings));
    });
    server.onMessage((m) => ws.send(wire.noteServer(m)));
  });
  await page.goto(url);
  return { page, wire, close: () => page.close() };
}

/** An 8-bit RGB image, or offline renders' floating-point grey levels (0 .. 255) per channel. */
export interface Rgb { width: number; height: number; data: ArrayLike<number>; }

export function frameRgb(frame: WireFrame): Rgb {
  assert.equal(frame.header.codec, "png", `frame ${frame.header.frame} is ${frame.header.codec}: pixel checks need the lossless codec`);
  const png = decodePng(frame.image);
  assert.equal(png.channels, 3);
  assert.deepEqual([png.width, png.height], [frame.header.width, frame.header.height]);
  return { width: png.width, height: png.height, data: png.data };
}

export function psnr(a: Rgb, b: Rgb): number {
  assert.deepEqual([a.width, a.height], [b.width, b.height], "images of different sizes");
  let sum = 0;
  for (let i = 0; i < a.data.length; i++) sum += (a.data[i] - b.data[i]) ** 2;
  const mse = sum / a.data.length;
  return mse === 0 ? Infinity : 10 * Math.log10((255 * 255) / mse);
}

export function backgroundOnly(width: number, height: number): Rgb {
  const data = new Uint8Array(width * height * 3);
  for (let i = 0; i < data.length; i++) data[i] = BACKGROUND_RGB8[i % 3];
  return { width, height, data };
}

/**
 * `apbr render --renderer reference` of the view: the session's camera, TFs (files in the
 * renderer's TF form, or preset names) and step at the frame's size, composited over the frame
 * background as the server does. The reference is the ground truth both server back ends (GL and
 * CPU) are held to, so the comparison does not depend on which one the server runs.
 */
export function offlineRender(storeOf: (dataset: string) => string, view: SessionView, step: number, width: number, height: number): Promise<Rgb> {
  // One request is rendered once per test file: every test starts from the same framing.
  const key = JSON.stringify([storeOf(view.dataset), view.camera, view.fields.map((f) => view.transferFunctions.get(f)), step, width, height])
    .replace(/"(type|id)":("[^"]*"|\d+),?/g, "");
  let image = offlineCache.get(key);
  if (!image) {
    image = renderOffline(storeOf, view, step, width, height);
    offlineCache.set(key, image);
  }
  return image;
}
const offlineCache = new Map<string, Promise<Rgb>>();

async function renderOffline(storeOf: (dataset: string) => string, view: SessionView, step: number, width: number, height: number): Promise<Rgb> {
  const dir = mkdtempSync(join(tmpdir(), "apbr-offline-"));
  try {
    const { type: _t, id: _i, ...camera } = view.camera;
    writeFileSync(join(dir, "camera.json"), JSON.stringify(camera));
    const tfArgs = view.fields.flatMap((field, i) => {
      const tf = view.transferFunctions.get(field);
      assert.ok(tf, `no TF for field ${field}`);
      if (typeof tf.preset === "string") return ["--tf", tf.preset];
      const { dt_ref, domain, colour, opacity } = tf;
      const file = join(dir, `tf${i}.json`);
      writeFileSync(file, JSON.stringify({ dt_ref, domain, colour, opacity }));
      return ["--tf", file];
    });
    const out = join(dir, "reference.png");
    await run(apbrTool, ["render", "--renderer", "reference", "--dataset", storeOf(view.dataset), "--step", String(step),
                         "--camera", join(dir, "camera.json"), ...tfArgs, "--size", `${width}x${height}`, "--out", out]);
    const png = decodePng(readFileSync(out));
    assert.equal(png.channels, 4, "apbr render writes RGBA PNG");
    // OpenImageIO writes PNG with unassociated alpha (colour / alpha, then 8 bits each).
    const data = new Float64Array(width * height * 3);
    for (let p = 0; p < width * height; p++) {
      const alpha = png.data[4 * p + 3] / 255;
      for (let c = 0; c < 3; c++) data[3 * p + c] = png.data[4 * p + c] * alpha + (1 - alpha) * FRAME_BACKGROUND[c] * 255;
    }
    return { width, height, data };
  } finally {
    removeDir(dir);
  }
}

/**
 * The bound a still frame of the expected estimator must meet against the offline reference.
 * What the two paths differ in, as RMS grey levels (0 .. 255):
 * - the server's renderer (GL or CPU) against the reference: > 70 dB, RMSE < 3.2e-4, 0.08 levels;
 * - the server rounds its composited colour to 8 bits: at most 0.5 levels (not uniform: the
 *   background, most of these frames, rounds by a fixed 0.4, 0.4, 0.5), so RMS <= 0.5;
 * - the offline PNG holds colour / alpha and alpha, each rounded to 8 bits, composited here in
 *   floating point as u a + (1 - a) bg: error a du + (u - bg) da with du, da uniform in +-0.5,
 *   RMS at most sqrt((a^2 + (u - bg)^2) / 12) <= 0.41.
 * Independent, they add to at most sqrt(0.08^2 + 0.5^2 + 0.41^2) = 0.65 levels: PSNR >= 51.8 dB
 * (measured here: 54.7 to 55.7 dB on GL, llvmpipe). The test asks 50 dB, which a frame fails
 * with an RMS error of 0.8 levels; a background-only frame of these scenes is 18-22 dB away.
 */
export const EXPECTED_PSNR_DB = 50;

/**
 * The newest frame, once it is still, drawn by the page, and the answer to every view change
 * sent: its request id is the newest change's, or what came after it only repeats its camera
 * (Wire.onlyRepeatsAfter), or no frame has come for a while after the newest change (another
 * change that leaves the view as it was is answered by no frame). The quiet time follows the
 * server's frame time.
 */
export async function settledFrame(viewer: Viewer, what: string): Promise<WireFrame> {
  const deadline = Date.now() + WAIT_MS;
  while (Date.now() < deadline) {
    const frames = viewer.wire.framesOfThisSession();
    const last = frames[frames.length - 1];
    const change = viewer.wire.lastChange();
    const quietMs = Math.max(1500, 3 * ((last?.header.render_ms ?? 0) + (last?.header.encode_ms ?? 0)) + 1000);
    const answered = typeof last?.header.request_id === "number" &&
                     (last.header.request_id >= change.id || viewer.wire.onlyRepeatsAfter(last.header.request_id));
    const quiet = Date.now() - change.at > quietMs;
    if (last?.header.still && (answered || quiet)) {
      if (!answered) console.log(`${what}: no frame answers request ${change.id}; taking frame ${last.header.frame} after ${quietMs} ms without frames`);
      const drawn = await viewer.page.evaluate(() =>
        (window as unknown as { apbr: { debugState(): { lastFrame: { frame: number } | null } } }).apbr.debugState().lastFrame?.frame ?? 0);
      if (drawn === last.header.frame && viewer.wire.framesOfThisSession().length === frames.length) return last;
    }
    await new Promise((r) => setTimeout(r, 50));
  }
  const last = viewer.wire.frames.at(-1);
  throw new Error(`timed out waiting for a still frame (${what}); last frame header ${JSON.stringify(last?.header)}, last change id ${viewer.wire.lastChange().id}`);
}

/** The canvas's own pixels (RGB), to check that the page draws the frame it was sent. */
export async function canvasRgb(page: Page): Promise<Rgb> {
  const { width, height, data } = await page.evaluate(() => {
    const canvas = document.querySelector("canvas.view-canvas") as HTMLCanvasElement;
    const rgba = canvas.getContext("2d")!.getImageData(0, 0, canvas.width, canvas.height).data;
    const rgb: number[] = [];
    for (let i = 0; i < rgba.length; i += 4) rgb.push(rgba[i], rgba[i + 1], rgba[i + 2]);
    return { width: canvas.width, height: canvas.height, data: rgb };
  });
  return { width, height, data };
}
