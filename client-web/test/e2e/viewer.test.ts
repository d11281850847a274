// End to end: the bundled client in Debian's chromium (headless, playwright-core) against a real
// apbr-server started here on a free port, over a small three-step synthetic dataset. One
// session walks through the states in order; each step saves a screenshot under the test output.
//
// Image checks compare the canvas on a coarse grey grid. The renderers are stochastic, so a
// "changed" image must differ from the previous one by clearly more than two renders of one
// unchanged view differ (measured here, not assumed).
import assert from "node:assert/strict";
import { join } from "node:path";
import { after, before, test } from "node:test";
import type { BrowserContext, Page } from "playwright-core";
import { apbrTool, missingResources, canvasPixels, debugState, launchBrowser, mean, meanAbsDifference, removeDir, run,
         screenshot, Server, tempDir, waitForFrameAfter, waitForSettled, waitForState } from "./support.js";

// ctest reads "# SKIP missing:" as skipped (tests/client-web/CMakeLists.txt).
const skip = missingResources();

let dataRoot = "";
let profile = "";
let server: Server;
let context: BrowserContext;
let page: Page;
/** Mean grey difference between two renders of one unchanged view: the noise floor. */
let noise = 0;
let framedView: number[] = [];
let framedCamera: unknown = null;
let lastImage: number[] = [];

/**
 * A change is real when the mean block difference is well above what two renders of one view
 * give. That mean is over 256 blocks whose absolute differences have a spread about their own
 * size, so its standard error is about noise / 16: 1.5 x noise is 8 standard errors away, and
 * 0.3 grey levels covers JPEG rounding when the noise is near zero.
 */
const changedBy = (a: number[], b: number[], floor: number) => meanAbsDifference(a, b) > 1.5 * floor + 0.3;
const changed = (a: number[], b: number[]) => changedBy(a, b, noise);
const figure = (what: string, a: number[], b: number[], floor = noise) =>
  console.log(`${what}: mean grey difference ${meanAbsDifference(a, b).toFixed(3)} (noise ${floor.toFixed(3)}, threshold ${(1.5 * floor + 0.3).toFixed(3)})`);

before(async () => {
  if (skip) return;
  dataRoot = tempDir("apbr-web-data-");
  await run(apbrTool, ["synth", "--out", join(dataRoot, "x.zarr"), "--dims", "64,32,32", "--steps", "3", "--seed", "7"]);
  // A second, smaller dataset for the picker.
  await run(apbrTool, ["synth", "--out", join(dataRoot, "y.zarr"), "--dims", "32,16,16", "--steps", "1", "--seed", "8"]);
  server = new Server(dataRoot);
  await server.start();
  ({ context, profile } = await launchBrowser({ width: 960, height: 1000 }));
  page = await context.newPage();
  page.on("pageerror", (e) => console.error(`page error: ${e.message}`));
});

after(async () => {
  await context?.close();
  await server?.stop();
  if (profile) removeDir(profile);
  if (dataRoot) removeDir(dataRoot);
});

/** Re-renders the current view without changing it, by re-sending the target quality it has. */
async function rerender(): Promise<number[]> {
  const before = await debugState(page);
  const current = await page.locator("#render-target-value").inputValue();
  await page.locator("#render-target-value").fill(current === "8" ? "9" : "8");
  await page.locator("#render-target-value").dispatchEvent("change");
  await waitForFrameAfter(page, before.lastFrame!.frame, "a re-rendered frame");
  await waitForSettled(page);
  return canvasPixels(page);
}

test("the page loads and connects", { skip }, async () => {
  await page.goto(`http://127.0.0.1:${server.port}/?view=128x128&dataset=x`);
  assert.equal(await page.title(), "APBR viewer");
  await waitForState(page, "connected with the dataset open", (s) => s.connection === "connected" && s.dataset === "x");
  assert.equal(await page.locator("#connection-status").textContent(), "connected");
  assert.deepEqual((await page.locator("#dataset option").allTextContents()).sort(), ["x", "y"]);
  assert.equal(await page.locator("#dataset").inputValue(), "x", "?dataset=x picked x");
  assert.equal(await page.locator(".tf-editor").count(), 2, "one TF editor per field (rbc, platelet)");
  await screenshot(page, "01-loaded");
});

test("the dataset picker opens another dataset and back", { skip }, async () => {
  const before = await debugState(page);
  await page.locator("#dataset").selectOption("y");
  await waitForState(page, "y open with a frame", (st) => st.dataset === "y" && (st.lastFrame?.frame ?? 0) > (before.lastFrame?.frame ?? 0));
  assert.equal(await page.locator("#time-step").isDisabled(), true, "one step: no slider");
  await screenshot(page, "01b-dataset-y");
  const y = await debugState(page);
  await page.locator("#dataset").selectOption("x");
  await waitForState(page, "x open again with a frame", (st) => st.dataset === "x" && (st.lastFrame?.frame ?? 0) > (y.lastFrame?.frame ?? 0));
  assert.equal(await page.locator("#time-step").isDisabled(), false);
});

test("the server's histograms are drawn under the TF editors", { skip }, async () => {
  const s = await waitForState(page, "a histogram per field, or the server saying it has none",
                               (st) => st.histograms.length >= 2 || st.histogramsUnavailable !== null);
  assert.equal(s.histogramsUnavailable, null, `the server answered histogram requests with ${s.histogramsUnavailable}`);
  assert.deepEqual([...s.histograms].sort(), ["platelet@0", "rbc@0"]);
  assert.match((await page.locator(".tf-editor .note").first().textContent()) ?? "", /histogram of step 0/);
});

test("frames arrive, are drawn and acknowledged", { skip }, async () => {
  // A small refinement target (8 ensembles) keeps every settled view quick on a CPU renderer,
  // and the expected estimator keeps I-PBR's noise low, so that small real changes stand out.
  await page.locator("#render-target-value").fill("8");
  await page.locator("#render-target-value").dispatchEvent("change");
  await page.locator("#render-estimator").selectOption("expected");
  await waitForState(page, "three frames drawn", (st) => st.framesDrawn >= 3 && st.stats !== null);
  // The server stops after max_unacked_frames (2) without acks: more frames mean acks flow.
  const s = await waitForSettled(page);
  assert.ok(s.stats!.frames_sent >= 3);
  assert.equal(s.errors.length, 0, `no errors shown: ${JSON.stringify(s.errors)}`);
  // Frames while moving may be smaller (resolution_scale_moving); the settled one is full size.
  assert.equal(s.lastFrame!.width, 128);
  assert.equal(s.lastFrame!.height, 128);
  framedView = await canvasPixels(page);
  framedCamera = s.camera;
  assert.ok(mean(framedView) > 1, `the canvas shows something (mean grey ${mean(framedView).toFixed(2)})`);
  noise = meanAbsDifference(framedView, await rerender());
  console.log(`render noise: mean grey difference ${noise.toFixed(3)} between two renders of one view`);
  lastImage = await canvasPixels(page);
  await screenshot(page, "02-first-frames");
});

test("a drag orbits the camera and changes the image", { skip }, async () => {
  const before = await debugState(page);
  const box = (await page.locator("canvas.view-canvas").boundingBox())!;
  await page.mouse.move(box.x + 20, box.y + 64);
  await page.mouse.down();
  for (let i = 1; i <= 12; i++) await page.mouse.move(box.x + 20 + i * 8, box.y + 64 + i * 2);
  await page.mouse.up();
  const s = await waitForState(page, "the camera to move", (st) => JSON.stringify(st.camera) !== JSON.stringify(before.camera));
  assert.deepEqual(s.camera!.target, before.camera!.target, "orbiting keeps the target");
  await waitForFrameAfter(page, before.lastFrame!.frame, "a frame of the new view");
  await waitForSettled(page);
  const image = await canvasPixels(page);
  figure("drag", image, lastImage);
  assert.ok(changed(image, lastImage), `drag: difference ${meanAbsDifference(image, lastImage).toFixed(3)}, noise ${noise.toFixed(3)}`);
  lastImage = image;
  await screenshot(page, "03-after-drag");
});

test("the time slider changes the step in the stats and the image", { skip }, async () => {
  const before = await debugState(page);
  await page.locator("#time-step").fill("2");
  const s = await waitForState(page, "stats and frame at step 2", (st) => st.stats?.step === 2 && st.lastFrame?.step === 2);
  assert.equal(s.playback.step, 2);
  await waitForSettled(page);
  assert.equal(await page.locator('[data-stat="step"]').textContent(), "2");
  const image = await canvasPixels(page);
  figure("step", image, lastImage);
  assert.ok(changed(image, lastImage), `step: difference ${meanAbsDifference(image, lastImage).toFixed(3)}, noise ${noise.toFixed(3)}`);
  assert.ok(before.lastFrame!.step === 0);
  lastImage = image;
  await screenshot(page, "04-step-2");
});

test("a transfer-function edit changes the image", { skip }, async () => {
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
  const s = await waitForState(page, "the rbc TF to change", (st) => {
    const tf = st.transferFunctions.find((t) => t.field === "rbc")!;
    return tf.opacity[tf.opacity.length - 1][1] > alpha + 0.3;
  });
  await waitForFrameAfter(page, before.lastFrame!.frame, "a frame with the new TF");
  await waitForSettled(page);
  const image = await canvasPixels(page);
  figure("TF", image, lastImage);
  assert.ok(changed(image, lastImage), `TF: difference ${meanAbsDifference(image, lastImage).toFixed(3)}, noise ${noise.toFixed(3)}`);
  assert.equal(s.errors.length, 0, `no errors shown: ${JSON.stringify(s.errors)}`);
  lastImage = image;
  await screenshot(page, "05-tf-edited");
});

test("forcing O-PBR, then I-PBR, shows in the stats", { skip }, async () => {
  await page.locator("#render-mode").selectOption("opbr");
  await waitForState(page, "O-PBR in use", (st) => st.stats?.mode === "opbr" && st.stats.renderer === "opbr" && st.lastFrame?.renderer === "opbr");
  await waitForSettled(page);
  assert.equal(await page.locator('[data-stat="renderer"]').textContent(), "O-PBR");
  await screenshot(page, "06-opbr");
  await page.locator("#render-mode").selectOption("ipbr");
  await waitForState(page, "I-PBR in use", (st) => st.stats?.mode === "ipbr" && st.stats.renderer === "ipbr" && st.lastFrame?.renderer === "ipbr");
  await waitForSettled(page);
  assert.equal(await page.locator('[data-stat="renderer"]').textContent(), "I-PBR");
  assert.equal(await page.locator('[data-stat="mode"]').textContent(), "I-PBR");
  lastImage = await canvasPixels(page);
  await screenshot(page, "07-ipbr");
});

test("play advances the steps and pause stops them", { skip }, async () => {
  await page.locator("#time-rate").fill("4");
  await page.locator("#time-rate").dispatchEvent("change");
  await page.locator("#time-play").click();
  assert.equal(await page.locator("#time-play").textContent(), "pause");
  const seen = new Set<number>();
  await waitForState(page, "frames of three steps while playing", (st) => {
    if (st.lastFrame) seen.add(st.lastFrame.step);
    return seen.size >= 3;
  });
  await page.locator("#time-play").click();
  const paused = await waitForSettled(page);
  assert.equal(paused.playback.play, false);
  const step = paused.lastFrame!.step;
  // Paused, the slider shows the step the server stopped at; put it back at step 2 for the rest.
  assert.equal(await page.locator("#time-step").inputValue(), String(step));
  await screenshot(page, "08-paused");
  if (step !== 2) {
    await page.locator("#time-step").fill("2");
    await waitForState(page, "step 2 again", (st) => st.lastFrame?.step === 2 && st.stats?.step === 2);
    await waitForSettled(page);
  }
  lastImage = await canvasPixels(page);
});

test("a server error is shown in the page", { skip }, async () => {
  // The panels never send a step past the end; a hand-made message does, and the server's answer
  // (out_of_range) must reach the user, not only the console.
  await page.evaluate(() => (window as unknown as { apbr: { debugSend(m: unknown): boolean } }).apbr.debugSend({ type: "time", step: 99, id: "bad-step" }));
  await page.locator("#errors .error").first().waitFor({ timeout: 30_000 });
  const text = (await page.locator("#errors .error").first().textContent()) ?? "";
  assert.match(text, /out_of_range/);
  assert.match(text, /time\.step/);
  await screenshot(page, "09-server-error");
  await page.locator("#errors .error .close").first().click();
});

test("stopping and restarting the server reconnects and restores the view", { skip }, async () => {
  // The noise of this view, which shows more of the noisy vessel wall than the first one did.
  lastImage = await canvasPixels(page);
  const viewNoise = meanAbsDifference(lastImage, await rerender());
  const before = await debugState(page);
  const port = server.port;
  await server.stop();
  await waitForState(page, "the page to notice", (st) => st.connection !== "connected");
  await screenshot(page, "10-server-stopped");
  await server.start(port);
  const s = await waitForState(page, "a new session with a frame", (st) =>
    st.connection === "connected" && st.reconnects >= 1 && st.session !== null && st.stats !== null &&
    st.stats.mode === "ipbr" && st.lastFrame !== null && st.lastFrame.step === 2 && st.lastFrame.frame < before.lastFrame!.frame + 100 &&
    st.stats.frames_sent >= 1 && st.stats.frames_sent < before.stats!.frames_sent);
  const settled = await waitForSettled(page);
  assert.equal(s.dataset, "x");
  assert.deepEqual(settled.camera, before.camera, "the camera is the one before the restart");
  assert.deepEqual(settled.transferFunctions, before.transferFunctions);
  assert.equal(settled.stats!.step, 2);
  assert.equal(settled.stats!.renderer, "ipbr");
  assert.equal(settled.render!.mode, "ipbr");
  const image = await canvasPixels(page);
  const toBefore = meanAbsDifference(image, lastImage);
  const toFramed = meanAbsDifference(image, framedView);
  figure("restored", image, lastImage, viewNoise);
  assert.ok(!changedBy(image, lastImage, viewNoise), `restored view: difference ${toBefore.toFixed(3)} to the view before, noise ${viewNoise.toFixed(3)}`);
  assert.ok(toBefore < toFramed, `closer to the view before (${toBefore.toFixed(3)}) than to the initial framing (${toFramed.toFixed(3)})`);
  await screenshot(page, "11-restored");
});

test("the wheel zooms and r resets the view to the server's framing", { skip }, async () => {
  const before = await debugState(page);
  const distance = (c: { eye: number[]; target: number[] }) => Math.hypot(...c.eye.map((v, i) => v - c.target[i]));
  const box = (await page.locator("canvas.view-canvas").boundingBox())!;
  await page.mouse.move(box.x + 64, box.y + 64);
  await page.mouse.wheel(0, -200);
  const zoomed = await waitForState(page, "the camera to come closer", (st) => distance(st.camera!) < 0.9 * distance(before.camera!));
  assert.deepEqual(zoomed.camera!.target, before.camera!.target);
  await page.locator("canvas.view-canvas").focus();
  await page.keyboard.press("r");
  const reset = await waitForState(page, "the camera to be reset", (st) => JSON.stringify(st.camera) === JSON.stringify(framedCamera));
  await waitForFrameAfter(page, reset.lastFrame!.frame, "a frame of the reset view");
  await waitForSettled(page);
  await screenshot(page, "12-reset");
});
