// End to end against a server that requires a token (server/README.md, "Security"): the page
// opened without it shows the server's refusal to the user and does not retry; opened with
// ?token= it connects and draws frames, and the token never appears on screen.
import assert from "node:assert/strict";
import { writeFileSync } from "node:fs";
import { join } from "node:path";
import { after, before, test } from "node:test";
import type { BrowserContext, Page } from "playwright-core";
import { apbrTool, missingResources, debugState, launchBrowser, removeDir, run, screenshot, Server,
         tempDir, waitForState } from "./support.js";

// ctest reads "# SKIP missing:" as skipped (tests/client-web/CMakeLists.txt).
const skip = missingResources();

const token = "e2e-token-0123456789abcdef";
let dataRoot = "";
let profile = "";
let server: Server;
let context: BrowserContext;
let page: Page;

before(async () => {
  if (skip) return;
  dataRoot = tempDir("apbr-web-token-");
  await run(apbrTool, ["synth", "--out", join(dataRoot, "x.zarr"), "--dims", "32,16,16", "--steps", "1", "--seed", "7"]);
  const tokenFile = join(dataRoot, "token");
  writeFileSync(tokenFile, `${token}\n`);
  server = new Server(dataRoot, ["--auth-token-file", tokenFile]);
  await server.start();
  ({ context, profile } = await launchBrowser({ width: 760, height: 600 }));
  page = await context.newPage();
  page.on("pageerror", (e) => console.error(`page error: ${e.message}`));
});

after(async () => {
  await context?.close();
  await server?.stop();
  if (profile) removeDir(profile);
  if (dataRoot) removeDir(dataRoot);
});

test("without the token the refusal is shown and not retried", { skip }, async () => {
  await page.goto(`http://127.0.0.1:${server.port}/?view=96x96`);
  await page.locator("#errors .error").first().waitFor({ timeout: 60_000 });
  const text = (await page.locator("#errors .error").first().textContent()) ?? "";
  assert.match(text, /unauthorized/);
  assert.match(text, /token/);
  await screenshot(page, "token-01-refused");
  // No reconnect loop: the refusal is final, so no second one arrives and no frame is drawn.
  await new Promise((r) => setTimeout(r, 2_000));
  const state = await debugState(page);
  assert.equal(state.lastFrame, null, "no frame without the token");
  assert.equal(state.errors.filter((e) => e.code === "unauthorized").length, 1, JSON.stringify(state.errors));
});

test("with ?token= the page connects and draws frames", { skip }, async () => {
  await page.goto(`http://127.0.0.1:${server.port}/?view=96x96&token=${token}`);
  await waitForState(page, "a frame drawn", (s) => s.connection === "connected" && (s.lastFrame?.frame ?? 0) > 0);
  const shown = (await page.locator("body").textContent()) ?? "";
  assert.ok(!shown.includes(token), "the token is not shown on the page");
  await screenshot(page, "token-02-connected");
});
