// End to end: the bundled client in Debian's chromium (headless, playwright-core) against a real
// apbr-server started here on a free port, over small volume-only synthetic datasets. Each test
// opens its own page, so its own session, and leaves nothing behind that another reads: they
// pass in any order (APBR_E2E_ORDER=reverse or shuffle:SEED runs them so). Each saves a
// screenshot under the test output.
//
// Pixels: the harness records the page's WebSocket (frames.ts). Still frames of the expected
// estimator (PNG) are compared with an offline `apbr render --renderer reference` of the request
// the wire shows (camera, TFs, step, size) at frames.ts's EXPECTED_PSNR_DB, and the canvas must
// hold exactly the frame it was sent. O-PBR frames (the forced mode, playback) are stochastic and
// biased by their particles' footprints; they are checked against the reference of their own
// step with bounds measured here (below). A background-only frame fails every test
// (APBR_E2E_BLANK_FRAMES=1 sends the page such frames).
import assert from "node:assert/strict";
import { join } from "node:path";
import { after, before } from "node:test";
import type { BrowserContext } from "playwright-core";
import { backgroundOnly, canvasRgb, EXPECTED_PSNR_DB, frameRgb, offlineRender, openViewer, psnr, type Rgb,
         settledFrame, type Viewer, type WireFrame } from "./frames.js";
import { debugState, launchBrowser, missingResources, removeDir, screenshot, Server, tempDir, testsInOrder,
         volumeOnlyStore, waitForState } from "./support.js";

// ctest reads "# SKIP missing:" as skipped (tests/client-web/CMakeLists.txt).
const skip = missingResources();

let dataRoot = "";
let profile = "";
let server: Server;
let context: BrowserContext;
const storeOf = (dataset: string) => join(dataRoot, `${dataset}.zarr`);

/**
 * O-PBR against the reference of its step, measured on this scene (64x64 playing frames, Lr 2;
 * 128x128 still frames of 2 sets): 26.6-26.7 dB to its own step, at most 24.2 dB to another
 * step, 20.3-20.7 dB for the background alone. An O-PBR frame must be 3 dB nearer its step's
 * reference than the background is (half the measured 6 dB), and 1 dB nearer than to any other
 * step's (under half the measured 2.4 dB).
 */
const OPBR_OVER_BACKGROUND_DB = 3;
const OPBR_OVER_OTHER_STEP_DB = 1;

before(async () => {
  if (skip) return;
  dataRoot = tempDir("apbr-web-data-");
  await Promise.all([volumeOnlyStore(storeOf("x"), "64,32,32", 3, 7),
                     // A second, smaller dataset for the picker.
                     volumeOnlyStore(storeOf("y"), "48,24,24", 1, 8)]);
  server = new Server(dataRoot);
  await server.start();
  ({ context, profile } = await launchBrowser({ width: 960, height: 1000 }));
});

after(async () => {
  await context?.close();
  await server?.stop();
  if (profile) removeDir(profile);
  if (dataRoot) removeDir(dataRoot);
});

/** The refinement target, through the render panel. */
async function setTargetEnsembles(v: Viewer, ensembles: number): Promise<void> {
  await v.page.locator("#render-target-value").fill(String(ensembles));
  await v.page.locator("#render-target-value").dispatchEvent("change");
}

function open(dataset = "x"): Promise<Viewer> {
  return openViewer(context, `http://127.0.0.1:${server.port}/?view=128x128&dataset=${dataset}`);
}

/** Runs `body` on a fresh page, closed afterwards whatever happens. */
async function onPage(body: (v: Viewer) => Promise<void>, dataset = "x"): Promise<void> {
  const v = await open(dataset);
  try {
    await body(v);
  } finally {
    await v.close();
  }
}

/**
 * Waits for the still frame that answers every change sent, and checks it: I-PBR, the step the
 * session is at, full size, within EXPECTED_PSNR_DB of the offline reference of the request, and
 * drawn on the canvas exactly. Returns the frame and its pixels.
 */
async function expectStillMatchesOffline(v: Viewer, what: string): Promise<{ frame: WireFrame; image: Rgb }> {
  const frame = await settledFrame(v, what);
  const view = v.wire.view();
  assert.equal(frame.header.renderer, "ipbr", `${what}: the still frame's renderer`);
  assert.equal(frame.header.step, view.step, `${what}: the frame shows the step asked for`);
  assert.deepEqual([frame.header.width, frame.header.height], [128, 128], `${what}: a still frame is full size`);
  const image = frameRgb(frame);
  const reference = await offlineRender(storeOf, view, frame.header.step, frame.header.width, frame.header.height);
  const db = psnr(image, reference);
  console.log(`${what}: frame ${frame.header.frame} ${db.toFixed(2)} dB from the offline render ` +
              `(bound ${EXPECTED_PSNR_DB}; background alone ${psnr(backgroundOnly(128, 128), reference).toFixed(2)} dB)`);
  assert.ok(db >= EXPECTED_PSNR_DB, `${what}: frame ${frame.header.frame} is ${db.toFixed(2)} dB from the offline render, bound ${EXPECTED_PSNR_DB} dB`);
  assert.equal(psnr(await canvasRgb(v.page), image), Infinity, `${what}: the canvas shows the frame as sent`);
  return { frame, image };
}

/** Two frames show different pictures: further apart than the bound one request's frames meet. */
function assertDiffer(a: Rgb, b: Rgb, what: string): void {
  const db = psnr(a, b);
  assert.ok(db < EXPECTED_PSNR_DB - 10, `${what}: the picture changed (${db.toFixed(2)} dB between the two frames)`);
}

/** How far an O-PBR frame is from the reference of each step (dB) and from the background alone. */
async function opbrDistances(v: Viewer, frame: WireFrame, steps: number): Promise<{ own: number; others: number[]; background: number }> {
  const { width, height, step } = frame.header;
  const image = frameRgb(frame);
  const view = v.wire.view();
  const references = await Promise.all(Array.from({ length: steps }, (_, s) => offlineRender(storeOf, view, s, width, height)));
  return { own: psnr(image, references[step]), others: references.filter((_, s) => s !== step).map((r) => psnr(image, r)),
           background: psnr(backgroundOnly(width, height), references[step]) };
}

/** Starts the offline renders opbrDistances will ask for (cached), while the page works. */
function prefetchStepReferences(v: Viewer, width: number, height: number): void {
  const view = v.wire.view();
  for (let s = 0; s < 3; s++) offlineRender(storeOf, view, s, width, height).catch(() => undefined);
}

function assertOpbrShowsItsStep(d: { own: number; others: number[]; background: number }, what: string): void {
  const text = `${what}: ${d.own.toFixed(2)} dB to its step's reference, ${d.others.map((o) => o.toFixed(2)).join(", ")} to the others', ` +
               `${d.background.toFixed(2)} for the background`;
  console.log(text);
  assert.ok(d.own >= d.background + OPBR_OVER_BACKGROUND_DB, text);
  for (const other of d.others) assert.ok(d.own >= other + OPBR_OVER_OTHER_STEP_DB, text);
}

const cases: [string, () => Promise<void>][] = [
  ["the page loads, connects and draws the offline render's picture, acking frames", () => onPage(async (v) => {
    const { page } = v;
    assert.equal(await page.title(), "APBR viewer");
    const s = await waitForState(page, "connected with the dataset open", (st) => st.connection === "connected" && st.dataset === "x");
    assert.equal(await page.locator("#connection-status").textContent(), "connected");
    assert.deepEqual((await page.locator("#dataset option").allTextContents()).sort(), ["x", "y"]);
    assert.equal(await page.locator("#dataset").inputValue(), "x", "?dataset=x picked x");
    assert.equal(await page.locator(".tf-editor").count(), 2, "one TF editor per field (rbc, platelet)");
    assert.equal(s.render?.mode, "auto");
    assert.equal(await page.locator("#render-codec").inputValue(), "png", "the panel shows the session's codec");
    await expectStillMatchesOffline(v, "first still frame");
    // A second ensemble refines the view further: more frames than max_unacked_frames (2), which
    // the server sends only when the page acks.
    await setTargetEnsembles(v, 2);
    const { frame } = await expectStillMatchesOffline(v, "two ensembles");
    assert.ok(frame.header.frame >= 3, `frames sent: ${frame.header.frame}`);
    await waitForState(page, "the last frame acked", () => v.wire.sentByPage("ack").some((m) => m.frame === frame.header.frame));
    const acked = new Set(v.wire.sentByPage("ack").map((m) => m.frame as number));
    assert.deepEqual(v.wire.frames.map((f) => f.header.frame).filter((id) => !acked.has(id)), [], "every frame acked");
    const drawn = await debugState(page);
    assert.equal(drawn.errors.length, 0, `no errors shown: ${JSON.stringify(drawn.errors)}`);
    await screenshot(page, "01-loaded");
  })],

  ["the dataset picker opens another dataset and back", () => onPage(async (v) => {
    const { page } = v;
    const x = await expectStillMatchesOffline(v, "x");
    await page.locator("#dataset").selectOption("y");
    await waitForState(page, "y open", (st) => st.dataset === "y");
    const y = await expectStillMatchesOffline(v, "y");
    assert.equal(v.wire.view().dataset, "y");
    assert.equal(await page.locator("#time-step").isDisabled(), true, "one step: no slider");
    assertDiffer(y.image, x.image, "x to y");
    await screenshot(page, "01b-dataset-y");
    await page.locator("#dataset").selectOption("x");
    await waitForState(page, "x open again", (st) => st.dataset === "x");
    const back = await expectStillMatchesOffline(v, "x again");
    assert.equal(await page.locator("#time-step").isDisabled(), false);
    assert.ok(psnr(back.image, x.image) >= EXPECTED_PSNR_DB, "x again shows what x showed first");
  })],

  ["the server's histograms are drawn under the TF editors", () => onPage(async (v) => {
    const { page } = v;
    await expectStillMatchesOffline(v, "first still frame");
    const s = await waitForState(page, "a histogram per field, or the server saying it has none",
                                 (st) => st.histograms.length >= 2 || st.histogramsUnavailable !== null);
    assert.equal(s.histogramsUnavailable, null, `the server answered histogram requests with ${s.histogramsUnavailable}`);
    assert.deepEqual([...s.histograms].sort(), ["platelet@0", "rbc@0"]);
    assert.match((await page.locator(".tf-editor .note").first().textContent()) ?? "", /histogram of step 0/);
  })],

  ["a drag orbits the camera and the frame follows", () => onPage(async (v) => {
    const { page } = v;
    const first = await expectStillMatchesOffline(v, "first still frame");
    const before = await debugState(page);
    const box = (await page.locator("canvas.view-canvas").boundingBox())!;
    await page.mouse.move(box.x + 20, box.y + 64);
    await page.mouse.down();
    for (let i = 1; i <= 12; i++) await page.mouse.move(box.x + 20 + i * 8, box.y + 64 + i * 2);
    await page.mouse.up();
    const s = await waitForState(page, "the camera to move", (st) => JSON.stringify(st.camera) !== JSON.stringify(before.camera));
    assert.deepEqual(s.camera!.target, before.camera!.target, "orbiting keeps the target");
    const dragged = await expectStillMatchesOffline(v, "after the drag");
    assert.notDeepEqual(v.wire.view().camera.eye, (v.wire.fromServer("opened")[0].camera as { eye: number[] }).eye, "the request has the new camera");
    assertDiffer(dragged.image, first.image, "drag");
    await screenshot(page, "03-after-drag");
  })],

  ["the time slider changes the step in the stats and the frame", () => onPage(async (v) => {
    const { page } = v;
    const first = await expectStillMatchesOffline(v, "step 0");
    await page.locator("#time-step").fill("2");
    await waitForState(page, "stats and frame at step 2", (st) => st.stats?.step === 2 && st.lastFrame?.step === 2);
    const moved = await expectStillMatchesOffline(v, "step 2");
    assert.equal(moved.frame.header.step, 2);
    assert.equal((await debugState(page)).playback.step, 2);
    await waitForState(page, "the stats panel at step 2", (st) => st.stats?.step === 2);
    assert.equal(await page.locator('[data-stat="step"]').textContent(), "2");
    assertDiffer(moved.image, first.image, "step 0 to 2");
    await screenshot(page, "04-step-2");
  })],

  ["a transfer-function edit changes the frame as the offline render of the new TF", () => onPage(async (v) => {
    const { page } = v;
    const first = await expectStillMatchesOffline(v, "the opened TFs");
    const before = await debugState(page);
    const rbcBefore = before.transferFunctions.find((t) => t.field === "rbc")!;
    // Drag the rbc opacity curve's last point (value 255, alpha 0.5) to the top: denser cells.
    const canvas = page.locator('canvas.tf-canvas[data-field="rbc"]');
    const box = (await canvas.boundingBox())!;
    const alpha = rbcBefore.opacity[rbcBefore.opacity.length - 1][1];
    const y = box.y + 110 - alpha * 106 - 2;
    await page.mouse.move(box.x + box.width - 2, y);
    await page.mouse.down();
    for (let i = 1; i <= 5; i++) await page.mouse.move(box.x + box.width - 2, y - (i * (y - box.y)) / 5);
    await page.mouse.up();
    await waitForState(page, "the rbc TF to change", (st) => {
      const tf = st.transferFunctions.find((t) => t.field === "rbc")!;
      return tf.opacity[tf.opacity.length - 1][1] > alpha + 0.3;
    });
    const edited = await expectStillMatchesOffline(v, "the edited TF");
    const sent = v.wire.view().transferFunctions.get("rbc")!.opacity as number[][];
    assert.ok(sent[sent.length - 1][1] > alpha + 0.3, `the request carries the edit: ${JSON.stringify(sent)}`);
    assertDiffer(edited.image, first.image, "TF");
    assert.equal((await debugState(page)).errors.length, 0);
    await screenshot(page, "05-tf-edited");
  })],

  ["forcing O-PBR, then I-PBR, shows in the frame headers, the pixels and the stats", () => onPage(async (v) => {
    const { page } = v;
    const expected = await expectStillMatchesOffline(v, "auto (I-PBR fits)");
    prefetchStepReferences(v, 128, 128);
    await setTargetEnsembles(v, 2); // O-PBR still frames of 2 particle sets, as measured
    await page.locator("#render-mode").selectOption("opbr");
    await waitForState(page, "O-PBR in the stats", (st) => st.stats?.mode === "opbr" && st.stats.renderer === "opbr");
    const opbr = await settledFrame(v, "O-PBR");
    assert.equal(opbr.header.renderer, "opbr", "the still frame's header says O-PBR");
    assert.deepEqual([opbr.header.width, opbr.header.height], [128, 128]);
    assertOpbrShowsItsStep(await opbrDistances(v, opbr, 3), "O-PBR still frame");
    // Not the I-PBR picture relabelled: O-PBR's particles leave it far from the exact image.
    assertDiffer(frameRgb(opbr), expected.image, "I-PBR to O-PBR");
    assert.equal(psnr(await canvasRgb(page), frameRgb(opbr)), Infinity, "the canvas shows the O-PBR frame");
    assert.equal(await page.locator('[data-stat="renderer"]').textContent(), "O-PBR");
    await screenshot(page, "06-opbr");
    await page.locator("#render-mode").selectOption("ipbr");
    await waitForState(page, "I-PBR in the stats", (st) => st.stats?.mode === "ipbr" && st.stats.renderer === "ipbr");
    const ipbr = await expectStillMatchesOffline(v, "forced I-PBR");
    assert.ok(psnr(ipbr.image, expected.image) >= EXPECTED_PSNR_DB, "I-PBR again shows the exact picture");
    assert.equal(await page.locator('[data-stat="renderer"]').textContent(), "I-PBR");
    assert.equal(await page.locator('[data-stat="mode"]').textContent(), "I-PBR");
    // The stats name the level of detail drawn, out of the dataset's levels (README 6.4 `lod`).
    assert.match((await page.locator('[data-stat="lod"]').textContent()) ?? "", /^\d+ of 0\.\.\d+/);
    await screenshot(page, "07-ipbr");
  })],

  ["forced O-PBR plays the steps in O-PBR frames and pause renders the step it stopped at", () => onPage(async (v) => {
    const { page } = v;
    await expectStillMatchesOffline(v, "before playing");
    // In mode auto the sample's bricks fit, so playing frames would be I-PBR (protocol/README.md
    // 5.5); forced O-PBR plays the per-step particle sets this test checks.
    await page.locator("#render-mode").selectOption("opbr");
    await waitForState(page, "O-PBR in the stats", (st) => st.stats?.mode === "opbr" && st.stats.renderer === "opbr");
    prefetchStepReferences(v, 64, 64);
    await setTargetEnsembles(v, 2); // playing frames of 2 particle sets, as measured
    await page.locator("#time-rate").fill("4");
    await page.locator("#time-rate").dispatchEvent("change");
    const firstPlaying = v.wire.frames.length;
    await page.locator("#time-play").click();
    assert.equal(await page.locator("#time-play").textContent(), "pause");
    await waitForState(page, "frames of three steps while playing", () =>
      new Set(v.wire.frames.slice(firstPlaying).filter((f) => f.header.renderer === "opbr").map((f) => f.header.step)).size >= 3);
    await page.locator("#time-play").click();
    // Playing frames (after the first, which may still be the paused view's) are O-PBR at the
    // moving size; each shows its own step.
    const playing = v.wire.frames.slice(firstPlaying).filter((f) => f.header.renderer === "opbr");
    const byStep = new Map(playing.map((f) => [f.header.step, f]));
    assert.deepEqual([...byStep.keys()].sort(), [0, 1, 2]);
    for (const [step, frame] of byStep) assertOpbrShowsItsStep(await opbrDistances(v, frame, 3), `playing frame ${frame.header.frame} (step ${step})`);
    const paused = await waitForState(page, "paused", (st) => !st.playback.play);
    assert.equal(paused.playback.play, false);
    await page.locator("#render-mode").selectOption("auto"); // the paused view's exact I-PBR picture
    const still = await settledFrame(v, "paused");
    const { frame } = await expectStillMatchesOfflineAt(v, still.header.step, "paused");
    // Paused, the slider shows the step the server stopped at.
    assert.equal(await page.locator("#time-step").inputValue(), String(frame.header.step));
    await screenshot(page, "08-paused");
  })],

  ["a server error is shown in the page", () => onPage(async (v) => {
    const { page } = v;
    await expectStillMatchesOffline(v, "first still frame");
    // The panels never send a step past the end; a hand-made message does, and the server's answer
    // (out_of_range) must reach the user, not only the console.
    await page.evaluate(() => (window as unknown as { apbr: { debugSend(m: unknown): boolean } }).apbr.debugSend({ type: "time", step: 99, id: "bad-step" }));
    await page.locator("#errors .error").first().waitFor({ timeout: 30_000 });
    const text = (await page.locator("#errors .error").first().textContent()) ?? "";
    assert.match(text, /out_of_range/);
    assert.match(text, /time\.step/);
    await screenshot(page, "09-server-error");
    await page.locator("#errors .error .close").first().click();
  })],

  ["stopping and restarting the server reconnects and restores the view", () => onPage(async (v) => {
    const { page } = v;
    // A state of its own to restore: step 2, orbited, I-PBR forced.
    await expectStillMatchesOffline(v, "opened");
    await page.locator("#time-step").fill("2");
    await page.locator("#render-mode").selectOption("ipbr");
    await page.locator("canvas.view-canvas").focus();
    await page.keyboard.press("ArrowLeft");
    const beforeRestart = await expectStillMatchesOffline(v, "before the restart");
    assert.equal(beforeRestart.frame.header.step, 2);
    const before = await debugState(page);
    const welcomes = v.wire.fromServer("welcome").length;
    const port = server.port;
    await server.stop();
    try {
      await waitForState(page, "the page to notice", (st) => st.connection !== "connected");
      await screenshot(page, "10-server-stopped");
    } finally {
      await server.start(port);
    }
    // A new server numbers its sessions from 1 again, so the id may be the one before: the new
    // session is the wire's next welcome.
    await waitForState(page, "a new session", (st) =>
      st.connection === "connected" && st.reconnects > before.reconnects && st.session !== null &&
      v.wire.fromServer("welcome").length > welcomes);
    const restored = await expectStillMatchesOffline(v, "restored");
    const settled = await debugState(page);
    assert.deepEqual(settled.camera, before.camera, "the camera is the one before the restart");
    assert.deepEqual(settled.transferFunctions, before.transferFunctions);
    assert.equal(restored.frame.header.step, 2);
    assert.equal(settled.render!.mode, "ipbr");
    assert.ok(restored.frame.header.frame < beforeRestart.frame.header.frame + 100, "frame ids started again");
    assert.ok(psnr(restored.image, beforeRestart.image) >= EXPECTED_PSNR_DB, "the restored frame is the picture before");
    await screenshot(page, "11-restored");
  })],

  ["the wheel zooms and r resets the view to the server's framing", () => onPage(async (v) => {
    const { page } = v;
    const framed = await expectStillMatchesOffline(v, "the server's framing");
    const before = await debugState(page);
    const distance = (c: { eye: number[]; target: number[] }) => Math.hypot(...c.eye.map((x, i) => x - c.target[i]));
    const box = (await page.locator("canvas.view-canvas").boundingBox())!;
    await page.mouse.move(box.x + 64, box.y + 64);
    await page.mouse.wheel(0, -200);
    const zoomed = await waitForState(page, "the camera to come closer", (st) => distance(st.camera!) < 0.9 * distance(before.camera!));
    assert.deepEqual(zoomed.camera!.target, before.camera!.target);
    const near = await expectStillMatchesOffline(v, "zoomed in");
    assertDiffer(near.image, framed.image, "zoom");
    await screenshot(page, "12-zoomed");
    await page.locator("canvas.view-canvas").focus();
    await page.keyboard.press("r");
    await waitForState(page, "the camera to be reset", (st) => JSON.stringify(st.camera) === JSON.stringify(before.camera));
    const reset = await expectStillMatchesOffline(v, "reset");
    assert.ok(psnr(reset.image, framed.image) >= EXPECTED_PSNR_DB, "reset shows the server's framing again");
    await screenshot(page, "12-reset");
  })],
];

/** expectStillMatchesOffline for a frame whose step the wire's time messages do not say (after playback). */
async function expectStillMatchesOfflineAt(v: Viewer, step: number, what: string): Promise<{ frame: WireFrame; image: Rgb }> {
  const frame = await settledFrame(v, what);
  assert.equal(frame.header.renderer, "ipbr", `${what}: the still frame's renderer`);
  assert.equal(frame.header.step, step);
  const image = frameRgb(frame);
  const reference = await offlineRender(storeOf, { ...v.wire.view(), step }, step, frame.header.width, frame.header.height);
  const db = psnr(image, reference);
  console.log(`${what}: frame ${frame.header.frame} (step ${step}) ${db.toFixed(2)} dB from the offline render`);
  assert.ok(db >= EXPECTED_PSNR_DB, `${what}: ${db.toFixed(2)} dB from the offline render, bound ${EXPECTED_PSNR_DB} dB`);
  assert.equal(psnr(await canvasRgb(v.page), image), Infinity, `${what}: the canvas shows the frame as sent`);
  return { frame, image };
}

testsInOrder(cases, skip);
