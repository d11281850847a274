// Entry point: reads the page's options from the URL (?dataset=NAME, ?view=WxH for a fixed view
// size, ?server=ws://host:port/ws, ?token=TOKEN for a server that requires one) and starts the
// application.
import { App } from "./app.js";
import { sessionUrl } from "./server-url.js";

function parseSize(text: string | null): { width: number; height: number } | null {
  const m = text ? /^(\d{1,5})x(\d{1,5})$/.exec(text) : null;
  if (!m) return null;
  const width = Number(m[1]), height = Number(m[2]);
  return width >= 1 && height >= 1 && width <= 16384 && height <= 16384 ? { width, height } : null;
}

const params = new URLSearchParams(location.search);
const root = document.getElementById("app");
if (!root) throw new Error("index.html has no #app element");
const app = new App({
  root,
  url: sessionUrl(location),
  workerUrl: new URL("frame-worker.js", location.href).href,
  fixedSize: parseSize(params.get("view")),
  dataset: params.get("dataset"),
});
(window as unknown as { apbr: App }).apbr = app;
app.start();
