// The canvas: frames decoded (in a worker where the browser has OffscreenCanvas-era
// createImageBitmap in workers, else on the main thread), drawn newest-first, acknowledged.
import type { DecodedFrame, FrameHeader, Viewport } from "./protocol.js";

/** `ticket` numbers decodes uniquely: frame ids restart with every session. */
interface Decoded { ticket: number; bitmap?: ImageBitmap; error?: string; }

/** Frames decoding at once. The server's window (max_unacked_frames, at most 64) bounds it too. */
const MAX_IN_FLIGHT = 64;

export interface ViewEvents {
  /** Called once per frame that is finished with (drawn, or dropped as stale); its id is acked. */
  onDrawn(header: FrameHeader, drawn: boolean): void;
  onDecodeError(header: FrameHeader, message: string): void;
  onViewport(viewport: Viewport, devicePixelRatio: number): void;
}

export class View {
  readonly canvas: HTMLCanvasElement;
  private readonly context: CanvasRenderingContext2D;
  private worker: Worker | null = null;
  private readonly inFlight = new Map<number, (d: Decoded) => void>();
  private nextTicket = 1;
  private newestDrawn = 0;
  /** Counts sessions: a decode that finishes after a reconnect belongs to the old one. */
  private epoch = 0;
  private viewport: Viewport = { width: 0, height: 0 };
  private ratio = 1;
  private resizeScheduled = false;
  framesDrawn = 0;
  lastHeader: FrameHeader | null = null;
  readonly offThread: boolean;

  constructor(private readonly container: HTMLElement, private readonly events: ViewEvents,
              workerUrl: string, private readonly fixedSize: Viewport | null) {
    this.canvas = document.createElement("canvas");
    this.canvas.className = "view-canvas";
    this.canvas.tabIndex = 0;
    container.appendChild(this.canvas);
    const context = this.canvas.getContext("2d");
    if (!context) throw new Error("this browser has no 2-D canvas");
    this.context = context;
    try {
      this.worker = new Worker(workerUrl);
      this.worker.onmessage = (event: MessageEvent<Decoded>) => this.inFlight.get(event.data.ticket)?.(event.data);
      this.worker.onerror = () => {
        // Decode on the main thread from now on; what was waiting on the worker fails (and is acked).
        this.worker = null;
        for (const [ticket, resolve] of [...this.inFlight]) resolve({ ticket, error: "the decoding worker failed" });
      };
    } catch {
      this.worker = null;
    }
    this.offThread = this.worker !== null;
    if (fixedSize) {
      this.canvas.style.width = `${fixedSize.width}px`;
      this.canvas.style.height = `${fixedSize.height}px`;
    }
    new ResizeObserver(() => this.scheduleResize()).observe(container);
    window.addEventListener("resize", () => this.scheduleResize());
    this.measure();
  }

  /** CSS size and device pixel ratio as the server should render them. */
  currentViewport(): { viewport: Viewport; devicePixelRatio: number } {
    return { viewport: { ...this.viewport }, devicePixelRatio: this.ratio };
  }

  async show(frame: DecodedFrame): Promise<void> {
    const { header, image } = frame;
    if (this.inFlight.size >= MAX_IN_FLIGHT) {
      this.events.onDrawn(header, false);
      return;
    }
    const epoch = this.epoch;
    let decoded: Decoded;
    try {
      decoded = await this.decode(header, image);
    } catch (e) {
      decoded = { ticket: 0, error: String((e as Error)?.message ?? e) };
    }
    if (epoch !== this.epoch) {
      // Acking it would name a frame the new session never sent.
      decoded.bitmap?.close();
      return;
    }
    if (decoded.error !== undefined || !decoded.bitmap) {
      this.events.onDecodeError(header, decoded.error ?? "no image");
      this.events.onDrawn(header, false);
      return;
    }
    // Decodes may finish out of order; an older frame never overwrites a newer one.
    if (header.frame < this.newestDrawn) {
      decoded.bitmap.close();
      this.events.onDrawn(header, false);
      return;
    }
    this.newestDrawn = header.frame;
    this.context.imageSmoothingEnabled = true;
    // Frames rendered while moving are smaller than the canvas (resolution_scale_moving): the
    // canvas upscales them to its whole area.
    this.context.drawImage(decoded.bitmap, 0, 0, this.canvas.width, this.canvas.height);
    decoded.bitmap.close();
    this.framesDrawn++;
    this.lastHeader = header;
    this.events.onDrawn(header, true);
  }

  /** A new session starts its frame ids at 1 again. */
  resetSession(): void {
    this.newestDrawn = 0;
    this.epoch++;
  }

  private decode(header: FrameHeader, image: Uint8Array): Promise<Decoded> {
    const ticket = this.nextTicket++;
    if (!this.worker) {
      return createImageBitmap(new Blob([image as BlobPart], { type: `image/${header.codec}` }))
        .then((bitmap) => ({ ticket, bitmap }));
    }
    // A copy of just the image, transferred: the socket's buffer also holds the header.
    const bytes = image.slice().buffer;
    return new Promise<Decoded>((resolve) => {
      this.inFlight.set(ticket, (d) => { this.inFlight.delete(ticket); resolve(d); });
      this.worker!.postMessage({ ticket, codec: header.codec, bytes }, [bytes]);
    });
  }

  private scheduleResize(): void {
    if (this.resizeScheduled) return;
    this.resizeScheduled = true;
    requestAnimationFrame(() => { this.resizeScheduled = false; this.measure(); });
  }

  private measure(): void {
    const rect = this.fixedSize ?? { width: this.container.clientWidth, height: this.container.clientHeight };
    const viewport = { width: Math.max(1, Math.round(rect.width)), height: Math.max(1, Math.round(rect.height)) };
    const ratio = window.devicePixelRatio || 1;
    if (!this.fixedSize) {
      this.canvas.style.width = `${viewport.width}px`;
      this.canvas.style.height = `${viewport.height}px`;
    }
    if (viewport.width === this.viewport.width && viewport.height === this.viewport.height && ratio === this.ratio) return;
    this.viewport = viewport;
    this.ratio = ratio;
    // Keep what is shown while the next frame at the new size is on its way.
    const old = this.canvas.width > 0 && this.canvas.height > 0 ? this.snapshot() : null;
    this.canvas.width = Math.round(viewport.width * ratio);
    this.canvas.height = Math.round(viewport.height * ratio);
    if (old) this.context.drawImage(old, 0, 0, this.canvas.width, this.canvas.height);
    this.events.onViewport(viewport, ratio);
  }

  private snapshot(): HTMLCanvasElement {
    const copy = document.createElement("canvas");
    copy.width = this.canvas.width;
    copy.height = this.canvas.height;
    copy.getContext("2d")?.drawImage(this.canvas, 0, 0);
    return copy;
  }
}
