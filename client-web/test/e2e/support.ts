// Shared pieces of the end-to-end tests: a real apbr-server on a free port, Debian's chromium
// driven by playwright-core, the page's debug state, test stores and the tests' order. What the
// page and the server exchange, and the pixel checks, are in frames.ts.
import { type ChildProcess, spawn } from "node:child_process";
import { existsSync, mkdirSync, mkdtempSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { test } from "node:test";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { type BrowserContext, chromium, type Page } from "playwright-core";

const here = dirname(fileURLToPath(import.meta.url));
export const clientDir = resolve(here, "..", "..");
export const sourceDir = resolve(clientDir, "..");

export const serverBinary = process.env.APBR_SERVER ?? join(sourceDir, "build", "release", "server", "apbr-server");
export const apbrTool = process.env.APBR_TOOL_APBR ?? join(sourceDir, "build", "release", "tools", "apbr", "apbr");
export const chromiumPath = process.env.APBR_CHROMIUM ?? "/usr/bin/chromium";
export const staticRoot = process.env.APBR_STATIC_ROOT ?? join(clientDir, "dist");
export const outputDir = process.env.APBR_TEST_OUTPUT ? join(process.env.APBR_TEST_OUTPUT, "client-web")
                                                       : join(sourceDir, "test-output", "client-web");

/** Longest wait for one server start, one page state or one frame (llvmpipe on a busy 2-core VM). */
export const WAIT_MS = 60_000;

/**
 * What these tests need that may be absent on a developer's machine: the server and tool
 * builds, chromium, the bundled client. Returns the skip reason ("missing: ..."), or false when
 * all are there. Under APBR_REQUIRE_ALL=1 (CI, which always has them) a missing one throws,
 * so the file fails instead of passing as skipped.
 */
export function missingResources(): string | false {
  const missing = [serverBinary, apbrTool, chromiumPath, join(staticRoot, "index.html")].filter((p) => !existsSync(p));
  if (missing.length === 0) return false;
  const reason = `missing: ${missing.join(", ")}`;
  if (process.env.APBR_REQUIRE_ALL === "1") throw new Error(`${reason} (APBR_REQUIRE_ALL=1 requires every test resource)`);
  return `${reason} (skipped; APBR_REQUIRE_ALL=1 makes this a failure, as in CI)`;
}

export function tempDir(prefix: string): string {
  return mkdtempSync(join(tmpdir(), prefix));
}

export function run(command: string, args: string[]): Promise<string> {
  return new Promise((resolvePromise, reject) => {
    const child = spawn(command, args, { stdio: ["ignore", "pipe", "pipe"] });
    let output = "";
    child.stdout.on("data", (d) => (output += d));
    child.stderr.on("data", (d) => (output += d));
    child.on("error", reject);
    child.on("close", (code) => (code === 0 ? resolvePromise(output) : reject(new Error(`${command} ${args.join(" ")}: exit ${code}\n${output}`))));
  });
}

export class Server {
  private child: ChildProcess | null = null;
  log = "";
  port = 0;

  /** `extraArgs` go on the server's command line after the test's defaults (a token file, ...). */
  constructor(private readonly dataRoot: string, private readonly extraArgs: string[] = []) {}

  /** Starts on `port` (0: a free one) and resolves once the server says where it listens. */
  async start(port = 0): Promise<number> {
    const child = spawn(serverBinary, ["--port", String(port), "--data-root", this.dataRoot, "--static-root", staticRoot,
                                       "--log-level", "info", "--session-budget-mb", "256", "--gpu-budget-mb", "1024", ...this.extraArgs],
                        { stdio: ["ignore", "pipe", "pipe"] });
    this.child = child;
    this.port = await new Promise<number>((resolvePromise, reject) => {
      const timer = setTimeout(() => reject(new Error(`apbr-server did not report a port in ${WAIT_MS} ms:\n${this.log}`)), WAIT_MS);
      const onData = (d: Buffer) => {
        this.log += d.toString();
        const m = /listening on http:\/\/[^:\s]+:(\d+)\//.exec(this.log);
        if (m) { clearTimeout(timer); resolvePromise(Number(m[1])); }
      };
      child.stdout!.on("data", onData);
      child.stderr!.on("data", onData);
      child.on("exit", (code) => { clearTimeout(timer); reject(new Error(`apbr-server exited (${code}):\n${this.log}`)); });
    });
    return this.port;
  }

  async stop(): Promise<void> {
    const child = this.child;
    this.child = null;
    if (!child || child.exitCode !== null) return;
    const exited = new Promise<void>((r) => child.once("exit", () => r()));
    child.kill("SIGTERM");
    const timer = setTimeout(() => child.kill("SIGKILL"), 10_000);
    await exited;
    clearTimeout(timer);
  }
}

/** Debian's chromium with a fresh profile (playwright passes it as --user-data-dir). */
export async function launchBrowser(viewport = { width: 760, height: 600 }): Promise<{ context: BrowserContext; profile: string }> {
  const profile = tempDir("apbr-chromium-");
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: chromiumPath, headless: true, viewport, deviceScaleFactor: 1,
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync"],
  });
  return { context, profile };
}

export function removeDir(path: string): void {
  rmSync(path, { recursive: true, force: true });
}

export type DebugState = {
  connection: string; reconnects: number; session: string | null; dataset: string | null; framesDrawn: number;
  lastFrame: { frame: number; step: number; renderer: string; width: number; height: number; still: boolean; request_id: unknown; render_ms: number; encode_ms: number } | null;
  stats: { renderer: string | null; mode: string; step: number; frames_sent: number } | null;
  camera: { eye: number[]; target: number[] } | null; playback: { step: number; play: boolean };
  render: { mode: string } | null; transferFunctions: { field: string; opacity: number[][] }[];
  histograms: string[]; histogramsUnavailable: string | null; errors: { code: string; message: string }[];
  offThreadDecode: boolean;
};

export function debugState(page: Page): Promise<DebugState> {
  return page.evaluate(() => (window as unknown as { apbr: { debugState(): unknown } }).apbr.debugState()) as Promise<DebugState>;
}

/** Waits until `predicate` holds for the page's state, polling; fails with the last state seen. */
export async function waitForState(page: Page, what: string, predicate: (s: DebugState) => boolean, timeoutMs = WAIT_MS): Promise<DebugState> {
  const deadline = Date.now() + timeoutMs;
  let state: DebugState | null = null;
  while (Date.now() < deadline) {
    try {
      state = await debugState(page);
      if (predicate(state)) return state;
    } catch {
      // The page may be between navigations.
    }
    await new Promise((r) => setTimeout(r, 100));
  }
  throw new Error(`timed out waiting for ${what}; last state: ${JSON.stringify(state)}`);
}

export async function screenshot(page: Page, name: string): Promise<string> {
  mkdirSync(outputDir, { recursive: true });
  const path = join(outputDir, `${name}.png`);
  await page.screenshot({ path });
  return path;
}

/**
 * Registers the cases with node:test in the order APBR_E2E_ORDER asks: as written (unset),
 * `reverse`, or `shuffle:SEED` (a seeded permutation, printed). Each case opens its own page and
 * session, so every order must pass.
 */
export function testsInOrder(cases: [string, () => Promise<void>][], skip: string | false): void {
  const order = process.env.APBR_E2E_ORDER ?? "";
  const list = [...cases];
  if (order === "reverse") list.reverse();
  else if (order.startsWith("shuffle:")) {
    let seed = Number(order.slice("shuffle:".length)) >>> 0;
    const random = () => { // mulberry32
      seed = (seed + 0x6d2b79f5) >>> 0;
      let t = seed;
      t = Math.imul(t ^ (t >>> 15), t | 1);
      t ^= t + Math.imul(t ^ (t >>> 7), t | 61);
      return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
    };
    for (let i = list.length - 1; i > 0; i--) {
      const j = Math.floor(random() * (i + 1));
      [list[i], list[j]] = [list[j], list[i]];
    }
  } else if (order !== "") throw new Error(`APBR_E2E_ORDER: expected reverse or shuffle:SEED, got '${order}'`);
  if (order) console.log(`test order (${order}): ${list.map(([name]) => name).join(" | ")}`);
  for (const [name, body] of list) test(name, { skip }, body);
}

/**
 * A synthetic store without its mesh: the vessel wall is drawn by stochastic transparency even
 * under the expected estimator, which would make frames noisy; volume-only, a still frame of the
 * expected estimator is exact up to rounding. The store's metadata lists its meshes
 * (`.zattrs` `apbr.meshes`); an empty list is a store without meshes.
 */
export async function volumeOnlyStore(path: string, dims: string, steps: number, seed: number): Promise<void> {
  await run(apbrTool, ["synth", "--out", path, "--dims", dims, "--steps", String(steps), "--seed", String(seed)]);
  const attributes = join(path, ".zattrs");
  const json = JSON.parse(readFileSync(attributes, "utf8")) as { apbr: { meshes: unknown[] } };
  json.apbr.meshes = [];
  writeFileSync(attributes, JSON.stringify(json));
  rmSync(join(path, "meshes"), { recursive: true, force: true });
}
