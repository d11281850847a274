// Message types, builders and readers for protocol version 1 (protocol/README.md). Builders emit
// exactly the keys the schema defines (the server rejects unknown keys), so every message leaves
// here already in its wire form; readers check what the client relies on and nothing more, since
// the server validates its own output against the same schema.

export const PROTOCOL_VERSION = 1;
export const CLIENT_NAME = "apbr-web 0.1.0";

export type Vec3 = [number, number, number];
export type RequestId = number | string;
export type Method = "opbr" | "ipbr";
export type RenderMode = "auto" | Method;
export type Estimator = "stochastic" | "expected";
export type Codec = "jpeg" | "png";
export type Projection = "perspective" | "orthographic";

export interface Viewport { width: number; height: number; }

export interface CameraState {
  eye: Vec3; target: Vec3; up: Vec3; projection: Projection;
  fov_y_deg: number; ortho_height: number; near: number; far: number;
}

export interface PlaybackState { step: number; play: boolean; rate: number; loop: boolean; }

export type ColourPoint = [number, number, number, number];
export type OpacityPoint = [number, number];

export interface TransferFunctionState {
  field: string; dt_ref: number; domain: "data" | "normalized";
  colour: ColourPoint[]; opacity: OpacityPoint[];
}

export type TargetQuality = { ensembles: number } | { psnr_db: number };

export interface RenderState {
  mode: RenderMode; lr: number; ensembles: number; estimator: Estimator;
  target_quality: TargetQuality; codec: Codec; jpeg_quality_moving: number;
  jpeg_quality_still: number; resolution_scale_moving: number;
}

export interface Limits {
  max_message_bytes: number; max_string_length: number; max_transfer_function_points: number;
  max_script_commands: number; max_json_depth: number; max_unacked_frames: number;
  max_image_size: number; max_messages_per_second: number;
}

export interface FieldDescription { name: string; type: string; range: [number, number] | null; units: string; }
export interface DatasetDescription {
  name: string; description: string; dims: [number, number, number]; spacing: Vec3;
  bounds: { min: Vec3; max: Vec3 }; fields: FieldDescription[]; steps: number;
  time_values: number[]; meshes: { name: string; colour: [number, number, number]; opacity: number }[];
  /** The levels of detail, level 0 first (protocol/README.md 6.2); optional on the wire. */
  levels?: { dims: [number, number, number]; spacing: Vec3 }[];
}

export interface RendererSwitch { from: Method; to: Method; reason: string; seconds: number; at_frame: number; }
/** What the APBR rule wants and why (README 6.4 `choice`); a predicted time is null where there is none. */
export interface MethodChoice { method: Method; reason: string; predicted_seconds: { opbr: number | null; ipbr: number | null }; }

export interface Welcome { type: "welcome"; request_id: RequestId | null; protocol: number; server: string; session: string; budget_bytes: number; limits: Limits; transfer_function_presets: string[]; idle_timeout_s: number; max_image_pixels: number | null; }
export interface Datasets { type: "datasets"; request_id: RequestId | null; list: DatasetDescription[]; }
export interface Opened {
  type: "opened"; request_id: RequestId | null; dataset: string; camera: CameraState;
  time: PlaybackState; transfer_functions: TransferFunctionState[]; render: RenderState;
  /** The most pixels (width x height) a frame may have in this session (README 6.3). */
  max_image_pixels: number;
}
export interface Stats {
  type: "stats"; request_id: RequestId | null; renderer: Method | null; backend: "gl" | "cpu" | null; mode: RenderMode;
  pending_switch: Method | null; budget_bytes: number; used_bytes: number; s_d_bytes: number | null;
  s_gpu_bytes: number; particle_bytes: number; brick_bytes: number; device_free_bytes: number | null;
  fps: number; latency_ms: number | null; ensembles: number; step: number; still: boolean;
  frames_sent: number; frames_dropped: number; last_switch: RendererSwitch | null;
  // Later additions to the message: a server from before them leaves them out.
  switches?: number; cache_hits?: number; cache_misses?: number; particle_cache_hits?: number;
  particle_cache_misses?: number; steps_skipped?: number; fallback?: string | null;
  choice?: MethodChoice | null;
  /** Levels of detail of the last frame (README 6.4 `lod`); absent from servers before it. */
  lod?: { level: number; ipbr_level: number; levels: number } | null;
}
export interface Histogram { type: "histogram"; request_id: RequestId | null; field: string; step: number; bins: number[]; range: [number, number]; }
export interface ErrorReply { type: "error"; request_id: RequestId | null; code: string; message: string; fatal: boolean; }
export interface Pong { type: "pong"; request_id: RequestId | null; }
export interface ScriptDone { type: "script_done"; request_id: RequestId | null; status: string; commands_run: number; frames: number; }

export type ServerMessage = Welcome | Datasets | Opened | Stats | Histogram | ErrorReply | Pong | ScriptDone;

export interface FrameHeader {
  type: "frame"; frame: number; request_id: RequestId | null; step: number; renderer: Method;
  ensembles: number; width: number; height: number; codec: Codec; render_ms: number;
  encode_ms: number; still: boolean; image_bytes: number; script_command: number | null;
}

/** Something the server sent that this client cannot read: a defect on one side, shown to the user. */
export class ProtocolReadError extends Error {}

// ---- client messages -------------------------------------------------------------------------

export type ClientMessage = Record<string, unknown> & { type: string; id?: RequestId };

function withId<T extends ClientMessage>(message: T, id?: RequestId): T {
  if (id !== undefined) message.id = id;
  return message;
}

export function hello(viewport: Viewport, devicePixelRatio: number, id?: RequestId): ClientMessage {
  return withId({ type: "hello", protocol: PROTOCOL_VERSION, viewport: wholeViewport(viewport),
                  device_pixel_ratio: clampRatio(devicePixelRatio), client: CLIENT_NAME }, id);
}

export function resize(viewport: Viewport, devicePixelRatio: number, id?: RequestId): ClientMessage {
  return withId({ type: "resize", viewport: wholeViewport(viewport), device_pixel_ratio: clampRatio(devicePixelRatio) }, id);
}

export function open(dataset: string, id?: RequestId): ClientMessage {
  return withId({ type: "open", dataset }, id);
}

export function camera(state: CameraState, id?: RequestId): ClientMessage {
  return withId({ type: "camera", eye: [...state.eye], target: [...state.target], up: [...state.up],
                  projection: state.projection, fov_y_deg: state.fov_y_deg, ortho_height: state.ortho_height,
                  near: state.near, far: state.far }, id);
}

export function time(update: Partial<PlaybackState>, id?: RequestId): ClientMessage {
  const message: ClientMessage = { type: "time" };
  for (const key of ["step", "play", "rate", "loop"] as const)
    if (update[key] !== undefined) message[key] = update[key];
  if (Object.keys(message).length === 1) throw new RangeError("time: at least one of step, play, rate, loop");
  return withId(message, id);
}

export function transferFunction(tf: TransferFunctionState, id?: RequestId): ClientMessage {
  return withId({ type: "transfer_function", field: tf.field, dt_ref: tf.dt_ref, domain: tf.domain,
                  colour: tf.colour.map((p) => [...p]), opacity: tf.opacity.map((p) => [...p]) }, id);
}

export function transferFunctionPreset(field: string, preset: string, id?: RequestId): ClientMessage {
  return withId({ type: "transfer_function", field, preset }, id);
}

const RENDER_KEYS = ["mode", "lr", "ensembles", "estimator", "target_quality", "codec", "jpeg_quality_moving",
                     "jpeg_quality_still", "resolution_scale_moving"] as const;

export function render(update: Partial<RenderState>, id?: RequestId): ClientMessage {
  const message: ClientMessage = { type: "render" };
  for (const key of RENDER_KEYS) {
    const value = update[key];
    if (value === undefined) continue;
    message[key] = key === "target_quality" ? { ...(value as TargetQuality) } : value;
  }
  if (Object.keys(message).length === 1) throw new RangeError("render: at least one setting");
  return withId(message, id);
}

export function ack(frame: number): ClientMessage { return { type: "ack", frame }; }
export function statsRequest(id?: RequestId): ClientMessage { return withId({ type: "stats_request" }, id); }
export function ping(id?: RequestId): ClientMessage { return withId({ type: "ping" }, id); }

export function histogramRequest(field: string, step?: number, bins?: number, id?: RequestId): ClientMessage {
  const message: ClientMessage = { type: "histogram_request", field };
  if (step !== undefined) message.step = step;
  if (bins !== undefined) message.bins = bins;
  return withId(message, id);
}

function wholeViewport(viewport: Viewport): Viewport {
  // The protocol takes integer CSS pixels in 1 .. 16384; a hidden or collapsed canvas measures 0.
  const clamp = (v: number) => Math.min(16384, Math.max(1, Math.round(v)));
  return { width: clamp(viewport.width), height: clamp(viewport.height) };
}

function clampRatio(ratio: number): number {
  return Number.isFinite(ratio) && ratio > 0 ? Math.min(16, ratio) : 1;
}

// ---- server messages -------------------------------------------------------------------------

const SERVER_TYPES = new Set(["welcome", "datasets", "opened", "stats", "histogram", "error", "pong", "script_done"]);

export function parseServerMessage(text: string): ServerMessage {
  let value: unknown;
  try {
    value = JSON.parse(text);
  } catch (e) {
    throw new ProtocolReadError(`server message: not JSON (${(e as Error).message})`);
  }
  if (typeof value !== "object" || value === null || Array.isArray(value))
    throw new ProtocolReadError("server message: not a JSON object");
  const type = (value as { type?: unknown }).type;
  if (typeof type !== "string" || !SERVER_TYPES.has(type))
    throw new ProtocolReadError(`server message: unknown type ${JSON.stringify(type)}`);
  if (!("request_id" in value)) throw new ProtocolReadError(`${type}: request_id missing`);
  return value as ServerMessage;
}

// ---- binary frames (section 7) ---------------------------------------------------------------

const JPEG_SIGNATURE = [0xff, 0xd8, 0xff];
const PNG_SIGNATURE = [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a];
const MAX_HEADER_BYTES = 65536;

export interface DecodedFrame { header: FrameHeader; image: Uint8Array; }

export function decodeFrame(buffer: ArrayBuffer): DecodedFrame {
  if (buffer.byteLength < 4) throw new ProtocolReadError(`frame: ${buffer.byteLength} bytes is shorter than the 4-byte length`);
  const headerLength = new DataView(buffer).getUint32(0, true);
  if (headerLength < 2 || headerLength > MAX_HEADER_BYTES)
    throw new ProtocolReadError(`frame: header length ${headerLength} is outside [2, ${MAX_HEADER_BYTES}]`);
  if (4 + headerLength > buffer.byteLength)
    throw new ProtocolReadError(`frame: header length ${headerLength} runs past the message (${buffer.byteLength} bytes)`);
  let header: FrameHeader;
  try {
    header = JSON.parse(new TextDecoder("utf-8", { fatal: true }).decode(new Uint8Array(buffer, 4, headerLength)));
  } catch (e) {
    throw new ProtocolReadError(`frame: header is not JSON (${(e as Error).message})`);
  }
  if (typeof header !== "object" || header === null || header.type !== "frame")
    throw new ProtocolReadError("frame: header is not a frame_header object");
  if (!Number.isSafeInteger(header.frame) || header.frame < 1) throw new ProtocolReadError(`frame.frame: ${header.frame} is not a frame id`);
  if (header.codec !== "jpeg" && header.codec !== "png") throw new ProtocolReadError(`frame.codec: ${JSON.stringify(header.codec)}`);
  const image = new Uint8Array(buffer, 4 + headerLength);
  if (image.length !== header.image_bytes)
    throw new ProtocolReadError(`frame.image_bytes: header says ${header.image_bytes}, message holds ${image.length}`);
  const signature = header.codec === "jpeg" ? JPEG_SIGNATURE : PNG_SIGNATURE;
  if (image.length < signature.length || signature.some((byte, i) => image[i] !== byte))
    throw new ProtocolReadError(`frame: image does not start with the ${header.codec} signature`);
  return { header, image };
}

/** The inverse of decodeFrame, for tests and tools. */
export function encodeFrame(header: FrameHeader, image: Uint8Array): ArrayBuffer {
  const headerBytes = new TextEncoder().encode(JSON.stringify(header));
  const out = new Uint8Array(4 + headerBytes.length + image.length);
  new DataView(out.buffer).setUint32(0, headerBytes.length, true);
  out.set(headerBytes, 4);
  out.set(image, 4 + headerBytes.length);
  return out.buffer;
}

/** Request ids are ordered only when the client chose integers; ours always are. */
export function requestIdAtLeast(id: RequestId | null, wanted: number): boolean {
  return typeof id === "number" && id >= wanted;
}
