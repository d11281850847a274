// End to end against a server that requires a token (server/README.md, "Security"): the page
// opened without it shows the server's refusal to the user and does not retry; opened with
// ?token= it connects and draws the offline render's picture, and the token never appears on
// screen. Each test on its own page (APBR_E2E_ORDER reorders them, as in viewer.test.ts).
import assert from "node:assert/strict";
import { writeFileSync } from "node:fs";
import { join } from "node:path";
import { after, before } from "node:test";
import type { BrowserContext } from "playwright-core";
import { backgroundOnly, canvasRgb, EXPECTED_PSNR_DB, frameRgb, offlineRender, openViewer, psnr, settledFrame } from "./frames.js";
import { debugState, launchBrowser, missingResources, removeDir, screenshot, Server, tempDir, testsInOrder,
         volumeOnlyStore, waitForState } from "./support.js";

// ctest reads "# SKIP missing:" as skipped (tests/client-web/CMakeLists.txt).
const skip = missingResources();

const token = "e2e-token-0123456789abcdef";
let dataRoot = "";
let profile = "";
let server: Server;
let context: BrowserContext;
const storeOf = (dataset: string) => join(dataRoot, `${dataset}.zarr`);

before(async () => {
  if (skip) return;
  dataRoot = tempDir("apbr-web-token-");
  await volumeOnlyStore(storeOf("x"), "48,24,24", 1, 8);
  const tokenFile = join(dataRoot, "token");
  writeFileSync(tokenFile, `${token}\n`);
  server = new Server(dataRoot, ["--auth-token-file", tokenFile]);
  await server.start();
  ({ context, profile } = await launchBrowser({ width: 760, height: 600 }));
});

after(async () => {
  await context?.close();
  await server?.stop();
  if (profile) removeDir(profile);
  if (dataRoot) removeDir(dataRoot);
});

testsInOrder([
  ["without the token the refusal is shown and not retried", async () => {
    const v = await openViewer(context, `http://127.0.0.1:${server.port}/?view=96x96`);
    try {
      const { page } = v;
      await page.locator("#errors .error").first().waitFor({ timeout: 60_000 });
      const text = (await page.locator("#errors .error").first().textContent()) ?? "";
      assert.match(text, /unauthorized/);
      assert.match(text, /token/);
      await screenshot(page, "token-01-refused");
      // No reconnect loop: the refusal is final, so no second one arrives and no frame is sent or drawn.
      await new Promise((r) => setTimeout(r, 2_000));
      const state = await debugState(page);
      assert.equal(state.lastFrame, null, "no frame drawn without the token");
      assert.equal(v.wire.frames.length, 0, "no frame sent without the token");
      assert.equal(v.wire.sentByPage("hello").length, 1, "one connection, not retried");
      assert.equal(state.errors.filter((e) => e.code === "unauthorized").length, 1, JSON.stringify(state.errors));
    } finally {
      await v.close();
    }
  }],

  ["with ?token= the page connects and draws the offline render's picture", async () => {
    const v = await openViewer(context, `http://127.0.0.1:${server.port}/?view=96x96&token=${token}`);
    try {
      const { page } = v;
      await waitForState(page, "connected with the dataset open", (s) => s.connection === "connected" && s.dataset === "x");
      const frame = await settledFrame(v, "with the token");
      assert.equal(frame.header.renderer, "ipbr");
      assert.deepEqual([frame.header.width, frame.header.height], [96, 96]);
      const image = frameRgb(frame);
      const reference = await offlineRender(storeOf, v.wire.view(), frame.header.step, 96, 96);
      const db = psnr(image, reference);
      console.log(`with the token: ${db.toFixed(2)} dB from the offline render (background alone ${psnr(backgroundOnly(96, 96), reference).toFixed(2)} dB)`);
      assert.ok(db >= EXPECTED_PSNR_DB, `${db.toFixed(2)} dB from the offline render, bound ${EXPECTED_PSNR_DB} dB`);
      assert.equal(psnr(await canvasRgb(page), image), Infinity, "the canvas shows the frame as sent");
      const shown = (await page.locator("body").textContent()) ?? "";
      assert.ok(!shown.includes(token), "the token is not shown on the page");
      await screenshot(page, "token-02-connected");
    } finally {
      await v.close();
    }
  }],
], skip);
