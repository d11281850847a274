// The statistics panel: the server's `stats` (README 6.4) and what the client measures itself
// (frames drawn per second, input-to-picture latency).
import type { FrameHeader, Stats } from "../protocol.js";
import { el, formatBytes } from "./dom.js";

const METHOD = { opbr: "O-PBR", ipbr: "I-PBR" } as const;

export class StatsPanel {
  readonly element: HTMLElement;
  private readonly cells = new Map<string, HTMLElement>();

  constructor() {
    const rows: [string, string][] = [
      ["renderer", "renderer in use"], ["backend", "back end"], ["mode", "mode requested"], ["pending", "switch pending"],
      ["budget", "session budget"], ["used", "GPU memory used"], ["device_free", "device free memory"],
      ["s_d", "S_D (bricks in view)"], ["s_gpu", "S_GPU (room for bricks)"], ["particles", "particle data"],
      ["bricks", "resident bricks"], ["fps", "fps (server / drawn)"], ["latency", "latency (server / input to picture)"],
      ["ensembles", "ensembles"], ["lod", "level of detail"], ["step", "step"], ["still", "still"], ["frames", "frames sent / dropped / drawn"],
      ["switch", "last switch"], ["switches", "switches"], ["fallback", "fallback"],
      ["cache", "brick cache hits / misses"], ["particle_cache", "particle cache hits / misses"],
      ["skipped", "steps skipped (playing)"], ["frame", "last frame"],
    ];
    const table = el("table", { className: "stats" });
    for (const [key, label] of rows) {
      const cell = el("td", { className: "value" });
      cell.dataset.stat = key;
      this.cells.set(key, cell);
      table.append(el("tr", {}, el("th", { textContent: label }), cell));
    }
    this.element = el("section", { className: "panel", id: "stats-panel" }, el("h2", { textContent: "Statistics" }), table);
  }

  private set(key: string, text: string): void {
    const cell = this.cells.get(key);
    if (cell) cell.textContent = text;
  }

  showStats(s: Stats, drawnFps: number, inputLatencyMs: number | null, framesDrawn: number): void {
    this.set("renderer", s.renderer ? METHOD[s.renderer] : "none yet");
    this.set("backend", s.backend === "gl" ? "GL" : s.backend === "cpu" ? "CPU" : "none yet");
    this.set("mode", s.mode === "auto" ? "auto" : METHOD[s.mode]);
    this.set("pending", s.pending_switch ? METHOD[s.pending_switch] : "none");
    this.set("budget", formatBytes(s.budget_bytes));
    this.set("used", `${formatBytes(s.used_bytes)} (${s.budget_bytes > 0 ? ((100 * s.used_bytes) / s.budget_bytes).toFixed(0) : "0"} %)`);
    this.set("device_free", s.device_free_bytes === null ? "not reported" : formatBytes(s.device_free_bytes));
    this.set("s_d", formatBytes(s.s_d_bytes));
    this.set("s_gpu", formatBytes(s.s_gpu_bytes));
    this.set("particles", formatBytes(s.particle_bytes));
    this.set("bricks", formatBytes(s.brick_bytes));
    this.set("fps", `${s.fps.toFixed(1)} / ${drawnFps.toFixed(1)}`);
    this.set("latency", `${s.latency_ms === null ? "n/a" : s.latency_ms.toFixed(0) + " ms"} / ${inputLatencyMs === null ? "n/a" : inputLatencyMs.toFixed(0) + " ms"}`);
    this.set("ensembles", String(s.ensembles));
    const l = s.lod;
    this.set("lod", l ? `${l.level} of 0..${l.levels - 1}${l.level === 0 ? " (full resolution)" : ""}${l.ipbr_level !== l.level ? `, I-PBR's ${l.ipbr_level}` : ""}` : "n/a");
    this.set("step", String(s.step));
    this.set("still", s.still ? "yes" : "no");
    this.set("frames", `${s.frames_sent} / ${s.frames_dropped} / ${framesDrawn}`);
    const w = s.last_switch;
    this.set("switch", w ? `${METHOD[w.from]} → ${METHOD[w.to]} (${w.reason}) in ${w.seconds.toFixed(2)} s, frame ${w.at_frame}` : "none");
    const count = (v: number | undefined) => (v === undefined ? "n/a" : String(v));
    this.set("switches", count(s.switches));
    this.set("fallback", s.fallback === undefined ? "n/a" : s.fallback ?? "none");
    this.set("cache", `${count(s.cache_hits)} / ${count(s.cache_misses)}`);
    this.set("particle_cache", `${count(s.particle_cache_hits)} / ${count(s.particle_cache_misses)}`);
    this.set("skipped", count(s.steps_skipped));
  }

  showFrame(h: FrameHeader): void {
    this.set("frame", `#${h.frame} ${METHOD[h.renderer]} step ${h.step}, ${h.width}×${h.height} ${h.codec}, ${h.ensembles} ens, render ${h.render_ms.toFixed(0)} ms, encode ${h.encode_ms.toFixed(0)} ms${h.still ? ", still" : ""}`);
  }
}
