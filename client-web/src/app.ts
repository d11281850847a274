// The application: one session's state, kept on the client so that a reconnect can replay it
// (README 4), wired between the connection, the view, the controls and the panels.
import presets from "apbr:presets";
import { cameraOf, FrameThrottle, type Orbit, orbitFromCamera } from "./camera.js";
import { Connection, type ConnectionStatus } from "./connection.js";
import { attachControls, SHORTCUTS } from "./controls.js";
import { el } from "./panels/dom.js";
import { RenderPanel } from "./panels/render.js";
import { StatsPanel } from "./panels/stats.js";
import { StatusBar } from "./panels/status.js";
import { TfEditor } from "./panels/tf-editor.js";
import { TimePanel } from "./panels/time.js";
import * as P from "./protocol.js";
import { View } from "./view.js";

/** View-changing messages remembered for the input-to-picture latency; older ones are forgotten. */
const MAX_TIMED_REQUESTS = 256;
/** After `opened`, how long to wait for the server's own histograms before asking for them. */
const HISTOGRAM_WAIT_MS = 1500;
const STATS_POLL_MS = 1000;
const HISTOGRAM_BINS = 128;

export interface AppOptions { root: HTMLElement; url: string; workerUrl: string; fixedSize: P.Viewport | null; dataset: string | null; }

export class App {
  private readonly connection: Connection;
  private readonly view: View;
  private readonly status: StatusBar;
  private readonly time: TimePanel;
  private readonly renderPanel: RenderPanel;
  private readonly stats: StatsPanel;
  private readonly tfContainer: HTMLElement;
  private readonly editors = new Map<string, TfEditor>();
  private readonly cameraThrottle: FrameThrottle<Orbit>;
  /** Dragging the time slider crosses many steps between two frames: only the newest is sent. */
  private readonly stepThrottle = new FrameThrottle<number>((step) => this.sendTimeNow({ step }));
  private readonly tfThrottles = new Map<string, FrameThrottle<P.TransferFunctionState>>();

  private nextId = 1;
  private helloSent = false;
  private welcome: P.Welcome | null = null;
  private datasets: P.DatasetDescription[] = [];
  private dataset: P.DatasetDescription | null = null;
  private wantedDataset: string | null;
  private orbit: Orbit | null = null;
  private home: Orbit | null = null;
  private transferFunctions = new Map<string, P.TransferFunctionState>();
  /** Set when a session with an open dataset was lost: the next `opened` replays our state. */
  private restore = false;
  private ackedUpTo = 0;
  private readonly sentAt = new Map<number, number>();
  private readonly histogramRequests = new Map<number, string>();
  private histogramsUnavailable: string | null = null;
  private histogramTimer: ReturnType<typeof setTimeout> | null = null;
  private readonly histogramSeen = new Set<string>();
  /** `field@step` asked for, so that each is asked once; cleared past this many (a long playback). */
  private readonly histogramAsked = new Set<string>();
  private static readonly MAX_HISTOGRAMS_ASKED = 1024;
  private sessionFramesDrawn = 0;
  private lastStats: P.Stats | null = null;
  private lastStatsAt = 0;
  private drawTimes: number[] = [];
  private inputLatencyMs: number | null = null;
  private connectionStatus: ConnectionStatus = "connecting";
  private reconnects = 0;
  private readonly errorsShown: { code: string; message: string }[] = [];
  /** The id of the newest `time` message: only frames at or after it say where time is. */
  private lastTimeRequest = 0;

  constructor(options: AppOptions) {
    this.wantedDataset = options.dataset;
    this.status = new StatusBar((name) => this.openDataset(name));
    this.time = new TimePanel((update) => this.sendTime(update));
    this.renderPanel = new RenderPanel((update) => this.sendViewChange(P.render(update, this.id())));
    this.stats = new StatsPanel();
    this.tfContainer = el("div", { id: "tf-editors" });
    const viewBox = el("div", { id: "view" });
    const shortcuts = el("details", { className: "panel" }, el("summary", { textContent: "Shortcuts" }),
      el("table", {}, ...SHORTCUTS.map(([keys, what]) => el("tr", {}, el("th", { textContent: keys }), el("td", { textContent: what })))));
    const aside = el("aside", { id: "panels" },
      el("div", { className: "column" }, this.time.element, this.renderPanel.element, this.stats.element),
      el("div", { className: "column" },
        el("section", { className: "panel", id: "tf-panel" }, el("h2", { textContent: "Transfer functions" }), this.tfContainer),
        shortcuts));
    const main = el("main", {}, el("div", { id: "view-column" }, viewBox, this.status.errorList), aside);
    options.root.replaceChildren(this.status.element, main);

    this.view = new View(viewBox, {
      onDrawn: (header, drawn) => this.frameDone(header, drawn),
      onDecodeError: (header, message) => this.showError({ code: "client", message: `frame ${header.frame}: could not decode the ${header.codec} image (${message})`, fatal: false }),
      onViewport: (viewport, ratio) => {
        if (this.helloSent && this.connection.connected) this.sendViewChange(P.resize(viewport, ratio, this.id()));
      },
    }, options.workerUrl, options.fixedSize);

    this.cameraThrottle = new FrameThrottle((orbit) => this.sendViewChange(P.camera(cameraOf(orbit), this.id())));
    attachControls(this.view.canvas, {
      orbit: () => this.orbit,
      home: () => this.home,
      viewHeight: () => this.view.currentViewport().viewport.height,
      onChange: (orbit, final) => {
        this.orbit = orbit;
        this.cameraThrottle.push(orbit);
        if (final) this.cameraThrottle.flush();
      },
      togglePlay: () => this.time.togglePlay(),
      stepBy: (delta) => this.time.stepBy(delta),
    });

    this.connection = new Connection(options.url, {
      onStatus: (s, detail) => this.onStatus(s, detail),
      onConnected: () => this.onConnected(),
      onMessage: (m) => this.onMessage(m),
      onFrame: (frame) => void this.view.show(frame),
      onReadError: (e) => this.showError({ code: "client", message: e.message, fatal: false }),
    });
    setInterval(() => this.pollStats(), STATS_POLL_MS);
  }

  start(): void { this.connection.start(); }

  /** What the end-to-end tests (and a curious user in the console) read. */
  debugState(): Record<string, unknown> {
    return {
      connection: this.connectionStatus, reconnects: this.reconnects, session: this.welcome?.session ?? null,
      dataset: this.dataset?.name ?? null, framesDrawn: this.view.framesDrawn, lastFrame: this.view.lastHeader,
      stats: this.lastStats, camera: this.orbit ? cameraOf(this.orbit) : null, playback: this.time.playback,
      render: this.renderPanel.settings, transferFunctions: [...this.transferFunctions.values()],
      histograms: [...this.histogramSeen], histogramsUnavailable: this.histogramsUnavailable,
      errors: [...this.errorsShown], offThreadDecode: this.view.offThread,
    };
  }

  /** Sends a message as it is, bypassing the panels: for tests of the server's error reporting. */
  debugSend(message: P.ClientMessage): boolean { return this.send(message); }

  private id(): number { return this.nextId++; }

  private send(message: P.ClientMessage): boolean { return this.connection.send(message); }

  /** Sends a message whose effect a frame will show, remembering when, for the latency figure. */
  private sendViewChange(message: P.ClientMessage): void {
    if (!this.send(message) || typeof message.id !== "number") return;
    this.sentAt.set(message.id, performance.now());
    if (this.sentAt.size > MAX_TIMED_REQUESTS) this.sentAt.delete(this.sentAt.keys().next().value!);
  }

  private onStatus(status: ConnectionStatus, detail: string): void {
    if (status === "reconnecting" && this.connectionStatus === "connected") {
      this.reconnects++;
      this.helloSent = false;
      if (this.dataset) this.restore = true;
    }
    this.connectionStatus = status;
    this.status.setStatus(status, detail);
  }

  private onConnected(): void {
    this.view.resetSession();
    this.ackedUpTo = 0;
    this.sessionFramesDrawn = 0;
    this.sentAt.clear();
    this.histogramRequests.clear();
    this.histogramsUnavailable = null;
    const { viewport, devicePixelRatio } = this.view.currentViewport();
    this.helloSent = this.send(P.hello(viewport, devicePixelRatio, this.id()));
  }

  private onMessage(m: P.ServerMessage): void {
    switch (m.type) {
      case "welcome":
        this.welcome = m;
        this.status.setSession(`${m.server}, session ${m.session}`);
        break;
      case "datasets": this.onDatasets(m); break;
      case "opened": this.onOpened(m); break;
      case "histogram": this.onHistogram(m); break;
      case "stats":
        this.lastStats = m;
        this.lastStatsAt = performance.now();
        this.showStats();
        break;
      case "error": this.onError(m); break;
      case "pong": case "script_done": break;
    }
  }

  private onDatasets(m: P.Datasets): void {
    this.datasets = m.list;
    const names = m.list.map((d) => d.name);
    const wanted = this.wantedDataset && names.includes(this.wantedDataset) ? this.wantedDataset : names[0] ?? null;
    if (this.restore && wanted !== this.wantedDataset) this.restore = false;
    this.status.setDatasets(m.list, wanted);
    if (wanted) this.send(P.open(wanted, this.id()));
    else this.showError({ code: "client", message: "the server offers no datasets", fatal: false });
  }

  private openDataset(name: string): void {
    this.wantedDataset = name;
    this.restore = false;
    this.sendViewChange(P.open(name, this.id()));
  }

  private onOpened(m: P.Opened): void {
    const description = this.datasets.find((d) => d.name === m.dataset) ?? null;
    const restoring = this.restore && this.dataset?.name === m.dataset && this.orbit !== null;
    this.restore = false;
    this.dataset = description;
    this.wantedDataset = m.dataset;
    this.status.selectDataset(m.dataset);
    const serverHome = orbitFromCamera(m.camera);
    if (!restoring) {
      this.orbit = serverHome;
      this.home = serverHome;
      this.transferFunctions = new Map(m.transfer_functions.map((tf) => [tf.field, tf]));
      if (description) this.time.setDataset(description, m.time);
      this.renderPanel.setState(m.render);
    } else {
      // The server's framing is the reset target again; everything else is ours to replay.
      this.home = serverHome;
      const playback = this.time.playback;
      const render = this.renderPanel.settings ?? m.render;
      if (description) this.time.setDataset(description, playback);
      this.sendViewChange(P.camera(cameraOf(this.orbit!), this.id()));
      for (const tf of this.transferFunctions.values())
        if (description?.fields.some((f) => f.name === tf.field)) this.sendViewChange(P.transferFunction(tf, this.id()));
      const steps = description?.steps ?? 1;
      this.lastTimeRequest = this.nextId;
      this.sendViewChange(P.time({ ...playback, step: Math.min(playback.step, steps - 1) }, this.id()));
      this.sendViewChange(P.render(render, this.id()));
    }
    this.buildEditors(description);
    this.histogramSeen.clear();
    this.histogramAsked.clear();
    if (this.histogramTimer) clearTimeout(this.histogramTimer);
    this.histogramTimer = setTimeout(() => this.requestMissingHistograms(), HISTOGRAM_WAIT_MS);
  }

  private buildEditors(description: P.DatasetDescription | null): void {
    this.editors.clear();
    this.tfThrottles.clear();
    const limit = this.welcome?.limits.max_transfer_function_points ?? 4096;
    const editors: HTMLElement[] = [];
    for (const tf of this.transferFunctions.values()) {
      const field = description?.fields.find((f) => f.name === tf.field);
      const throttle = new FrameThrottle<P.TransferFunctionState>((state) => this.sendViewChange(P.transferFunction(state, this.id())));
      this.tfThrottles.set(tf.field, throttle);
      const editor = new TfEditor(tf, field?.range ?? null, limit, presets, {
        onEdit: (state) => {
          this.transferFunctions.set(state.field, state);
          throttle.push(state);
        },
        onPreset: (fieldName, preset) => {
          this.transferFunctions.set(fieldName, this.editors.get(fieldName)!.state);
          this.sendViewChange(P.transferFunctionPreset(fieldName, preset, this.id()));
        },
      });
      this.editors.set(tf.field, editor);
      editors.push(editor.element);
    }
    if (editors.length === 0) editors.push(el("div", { className: "note", textContent: "this dataset has no fields" }));
    this.tfContainer.replaceChildren(...editors);
  }

  private onHistogram(m: P.Histogram): void {
    this.histogramSeen.add(`${m.field}@${m.step}`);
    if (typeof m.request_id === "number") this.histogramRequests.delete(m.request_id);
    this.editors.get(m.field)?.setHistogram(m);
  }

  private requestMissingHistograms(step?: number): void {
    if (this.histogramsUnavailable !== null) return;
    const at = step ?? this.time.playback.step;
    if (this.histogramAsked.size > App.MAX_HISTOGRAMS_ASKED) this.histogramAsked.clear();
    for (const field of this.editors.keys()) {
      const key = `${field}@${at}`;
      if (this.histogramSeen.has(key) || this.histogramAsked.has(key)) continue;
      const id = this.id();
      if (this.send(P.histogramRequest(field, at, HISTOGRAM_BINS, id))) {
        this.histogramRequests.set(id, field);
        this.histogramAsked.add(key);
      }
    }
  }

  private onError(m: P.ErrorReply): void {
    if (m.fatal) this.connection.noteFatal(m.code);
    const histogramField = typeof m.request_id === "number" ? this.histogramRequests.get(m.request_id) : undefined;
    if (histogramField !== undefined) {
      // A server without histograms answers every request the same way: say so once, in the editors.
      this.histogramRequests.delete(m.request_id as number);
      this.histogramsUnavailable = `${m.code}: ${m.message}`;
      for (const editor of this.editors.values()) editor.setHistogramUnavailable(this.histogramsUnavailable);
      return;
    }
    this.showError(m);
  }

  private showError(error: { code: string; message: string; fatal: boolean }): void {
    this.errorsShown.push({ code: error.code, message: error.message });
    if (this.errorsShown.length > 20) this.errorsShown.shift();
    this.status.showError(error);
  }

  private sendTime(update: Partial<P.PlaybackState>): void {
    if (!this.dataset) return;
    const keys = Object.keys(update);
    if (keys.length === 1 && keys[0] === "step") {
      this.stepThrottle.push(update.step!);
      return;
    }
    this.stepThrottle.flush();
    this.sendTimeNow(update);
  }

  private sendTimeNow(update: Partial<P.PlaybackState>): void {
    this.lastTimeRequest = this.nextId;
    this.sendViewChange(P.time(update, this.id()));
    if (update.step !== undefined && !this.time.playback.play) this.requestMissingHistograms(update.step);
  }

  private frameDone(header: P.FrameHeader, drawn: boolean): void {
    if (header.frame > this.ackedUpTo) {
      this.ackedUpTo = header.frame;
      this.send(P.ack(header.frame));
    }
    if (!drawn) return;
    const now = performance.now();
    this.drawTimes.push(now);
    while (this.drawTimes.length > 0 && now - this.drawTimes[0] > 1000) this.drawTimes.shift();
    if (typeof header.request_id === "number") {
      const sent = this.sentAt.get(header.request_id);
      if (sent !== undefined) {
        this.inputLatencyMs = now - sent;
        for (const id of this.sentAt.keys()) if (id <= header.request_id) this.sentAt.delete(id);
      }
    }
    if (this.time.playback.play || P.requestIdAtLeast(header.request_id, this.lastTimeRequest)) this.time.showStep(header.step);
    // Paused somewhere new (playback stopped there): the editors want that step's histogram.
    if (!this.time.playback.play) this.requestMissingHistograms(header.step);
    this.sessionFramesDrawn++;
    this.stats.showFrame(header);
    this.showStats();
  }

  private showStats(): void {
    if (this.lastStats) this.stats.showStats(this.lastStats, this.drawTimes.length, this.inputLatencyMs, this.sessionFramesDrawn);
  }

  private pollStats(): void {
    if (!this.helloSent || !this.connection.connected) return;
    if (performance.now() - this.lastStatsAt >= STATS_POLL_MS) this.send(P.statsRequest(this.id()));
  }
}
