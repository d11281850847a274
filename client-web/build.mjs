// Bundles the client into dist/: app.js (the page), frame-worker.js (image decoding), the static
// files, and the transfer-function presets of config/tf/ embedded as the module "apbr:presets".
import * as esbuild from "esbuild";
import { copyFileSync, mkdirSync, readdirSync, readFileSync, rmSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const out = join(here, "dist");
const presetDir = join(here, "..", "config", "tf");

const presetsPlugin = {
  name: "apbr-presets",
  setup(build) {
    build.onResolve({ filter: /^apbr:presets$/ }, () => ({ path: presetDir, namespace: "apbr-presets" }));
    build.onLoad({ filter: /.*/, namespace: "apbr-presets" }, () => {
      const presets = {};
      for (const file of readdirSync(presetDir).filter((f) => f.endsWith(".json")).sort())
        presets[file.replace(/\.json$/, "")] = JSON.parse(readFileSync(join(presetDir, file), "utf8"));
      return { contents: JSON.stringify(presets), loader: "json", watchFiles: readdirSync(presetDir).map((f) => join(presetDir, f)) };
    });
  },
};

rmSync(out, { recursive: true, force: true });
mkdirSync(out, { recursive: true });
await esbuild.build({
  entryPoints: { app: join(here, "src", "main.ts"), "frame-worker": join(here, "src", "frame-worker.ts") },
  bundle: true, format: "iife", target: ["chrome110", "firefox115", "safari16"], outdir: out,
  sourcemap: true, minify: process.env.APBR_WEB_MINIFY !== "0", logLevel: "warning", plugins: [presetsPlugin],
});
for (const file of readdirSync(join(here, "static"))) copyFileSync(join(here, "static", file), join(out, file));
console.log(`client-web: bundle written to ${out}`);
