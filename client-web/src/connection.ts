// One WebSocket to the server's /ws, reconnected with bounded exponential back-off. The connection
// knows nothing of sessions: on every (re)connect it calls onConnected, where the application
// sends hello and replays its state (README 4: a reconnecting client restores its state itself).
import { type ClientMessage, decodeFrame, type DecodedFrame, parseServerMessage, ProtocolReadError,
         type ServerMessage } from "./protocol.js";
import { redactToken } from "./server-url.js";

export type ConnectionStatus = "connecting" | "connected" | "reconnecting" | "closed";

export interface ConnectionEvents {
  onStatus(status: ConnectionStatus, detail: string): void;
  onConnected(): void;
  onMessage(message: ServerMessage): void;
  onFrame(frame: DecodedFrame): void;
  onReadError(error: ProtocolReadError): void;
}

/** Back-off between reconnection attempts: doubles from the first to the last, then stays. */
export const RECONNECT_FIRST_MS = 250;
export const RECONNECT_MAX_MS = 4000;

export function reconnectDelay(attempt: number): number {
  return Math.min(RECONNECT_MAX_MS, RECONNECT_FIRST_MS * 2 ** Math.min(attempt, 16));
}

/** Fatal codes after which a new connection would be refused the same way (a wrong token, a
 *  refused origin, a full server, another protocol version); shutting_down and idle_timeout are
 *  worth a retry. */
export function refusesReconnect(code: string): boolean {
  return code === "server_full" || code === "version_mismatch" || code === "unauthorized" || code === "origin_not_allowed";
}

export class Connection {
  private socket: WebSocket | null = null;
  private attempt = 0;
  private timer: ReturnType<typeof setTimeout> | null = null;
  private stopped = false;
  /** Set by a fatal server error (server_full, version_mismatch, ...): retrying would fail the same way. */
  private refuseReconnect = false;
  /** The URL as the status line shows it: the token never appears on screen. */
  private readonly shownUrl: string;

  constructor(private readonly url: string, private readonly events: ConnectionEvents) {
    this.shownUrl = redactToken(url);
  }

  start(): void {
    this.stopped = false;
    this.refuseReconnect = false;
    this.connect();
  }

  stop(): void {
    this.stopped = true;
    if (this.timer) clearTimeout(this.timer);
    this.socket?.close(1000, "client stopped");
  }

  /** Messages sent while disconnected are dropped: the state replay on reconnect supersedes them. */
  send(message: ClientMessage): boolean {
    if (!this.socket || this.socket.readyState !== WebSocket.OPEN) return false;
    this.socket.send(JSON.stringify(message));
    return true;
  }

  get connected(): boolean { return this.socket?.readyState === WebSocket.OPEN; }

  /** A fatal error other than a shutdown means the server will refuse us again: stop retrying. */
  noteFatal(code: string): void {
    if (refusesReconnect(code)) this.refuseReconnect = true;
  }

  private connect(): void {
    this.events.onStatus(this.attempt === 0 ? "connecting" : "reconnecting", this.shownUrl);
    const socket = new WebSocket(this.url);
    socket.binaryType = "arraybuffer";
    this.socket = socket;
    socket.onopen = () => {
      this.attempt = 0;
      this.events.onStatus("connected", this.shownUrl);
      this.events.onConnected();
    };
    socket.onmessage = (event: MessageEvent) => {
      try {
        if (event.data instanceof ArrayBuffer) this.events.onFrame(decodeFrame(event.data));
        else this.events.onMessage(parseServerMessage(String(event.data)));
      } catch (e) {
        if (e instanceof ProtocolReadError) this.events.onReadError(e);
        else throw e;
      }
    };
    socket.onclose = (event: CloseEvent) => {
      if (this.socket !== socket) return;
      this.socket = null;
      if (this.stopped || this.refuseReconnect) {
        this.events.onStatus("closed", event.reason || `closed (${event.code})`);
        return;
      }
      const delay = reconnectDelay(this.attempt++);
      this.events.onStatus("reconnecting", `connection lost (${event.code}); retrying in ${(delay / 1000).toFixed(1)} s`);
      this.timer = setTimeout(() => this.connect(), delay);
    };
  }
}
