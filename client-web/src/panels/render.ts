// Render settings (README 5.7): every control sends a partial `render` update of its own key.
import type { RenderState, TargetQuality } from "../protocol.js";
import { el } from "./dom.js";

type NumberKey = "lr" | "ensembles" | "jpeg_quality_moving" | "jpeg_quality_still" | "resolution_scale_moving";

const NUMBER_CONTROLS: { key: NumberKey; label: string; min: number; max: number; step: number; integer: boolean }[] = [
  { key: "lr", label: "Lr (O-PBR sets per frame)", min: 1, max: 4096, step: 1, integer: true },
  { key: "ensembles", label: "N (I-PBR ensembles per frame)", min: 1, max: 4096, step: 1, integer: true },
  { key: "jpeg_quality_moving", label: "JPEG quality, moving", min: 1, max: 100, step: 1, integer: true },
  { key: "jpeg_quality_still", label: "JPEG quality, still", min: 1, max: 100, step: 1, integer: true },
  { key: "resolution_scale_moving", label: "resolution while moving", min: 0.1, max: 1, step: 0.05, integer: false },
];

export class RenderPanel {
  readonly element: HTMLElement;
  private readonly mode: HTMLSelectElement;
  private readonly estimator: HTMLSelectElement;
  private readonly codec: HTMLSelectElement;
  private readonly qualityKind: HTMLSelectElement;
  private readonly qualityValue: HTMLInputElement;
  private readonly numbers = new Map<NumberKey, HTMLInputElement>();
  private state: RenderState | null = null;

  constructor(private readonly onChange: (update: Partial<RenderState>) => void) {
    const select = (id: string, options: [string, string][]) =>
      el("select", { id }, ...options.map(([value, text]) => el("option", { value, textContent: text })));
    this.mode = select("render-mode", [["auto", "auto (APBR)"], ["opbr", "O-PBR"], ["ipbr", "I-PBR"]]);
    this.estimator = select("render-estimator", [["stochastic", "stochastic"], ["expected", "expected"]]);
    this.codec = select("render-codec", [["jpeg", "JPEG"], ["png", "PNG"]]);
    this.qualityKind = select("render-target-kind", [["ensembles", "ensembles"], ["psnr_db", "PSNR dB"]]);
    this.qualityValue = el("input", { type: "number", id: "render-target-value", min: "1", max: "4096", step: "1" });
    this.mode.addEventListener("change", () => this.send({ mode: this.mode.value as RenderState["mode"] }));
    this.estimator.addEventListener("change", () => this.send({ estimator: this.estimator.value as RenderState["estimator"] }));
    this.codec.addEventListener("change", () => this.send({ codec: this.codec.value as RenderState["codec"] }));
    const sendQuality = () => {
      const value = Number(this.qualityValue.value);
      const kind = this.qualityKind.value;
      const ok = kind === "ensembles" ? Number.isInteger(value) && value >= 1 && value <= 4096 : value > 0 && value <= 100;
      if (!ok) { this.show(); return; }
      const target: TargetQuality = kind === "ensembles" ? { ensembles: value } : { psnr_db: value };
      this.send({ target_quality: target });
    };
    this.qualityKind.addEventListener("change", () => {
      this.qualityValue.value = this.qualityKind.value === "ensembles" ? "256" : "40";
      this.qualityValue.max = this.qualityKind.value === "ensembles" ? "4096" : "100";
      sendQuality();
    });
    this.qualityValue.addEventListener("change", sendQuality);
    const rows: HTMLElement[] = [
      el("label", { className: "field" }, "mode", this.mode),
    ];
    for (const c of NUMBER_CONTROLS) {
      const input = el("input", { type: "number", id: `render-${c.key.replaceAll("_", "-")}`, min: String(c.min), max: String(c.max), step: String(c.step) });
      input.addEventListener("change", () => {
        const value = Number(input.value);
        if (!(value >= c.min && value <= c.max) || (c.integer && !Number.isInteger(value))) { this.show(); return; }
        this.send({ [c.key]: value } as Partial<RenderState>);
      });
      this.numbers.set(c.key, input);
      rows.push(el("label", { className: "field" }, c.label, input));
    }
    rows.push(el("label", { className: "field" }, "target quality", el("span", {}, this.qualityKind, this.qualityValue)));
    rows.push(el("label", { className: "field" }, "estimator", this.estimator));
    rows.push(el("label", { className: "field" }, "codec", this.codec));
    this.element = el("section", { className: "panel", id: "render-panel" }, el("h2", { textContent: "Rendering" }), ...rows);
  }

  get settings(): RenderState | null { return this.state ? structuredClone(this.state) : null; }

  setState(state: RenderState): void {
    this.state = structuredClone(state);
    this.show();
  }

  private send(update: Partial<RenderState>): void {
    if (this.state) this.state = { ...this.state, ...update };
    this.onChange(update);
  }

  private show(): void {
    const s = this.state;
    if (!s) return;
    this.mode.value = s.mode;
    this.estimator.value = s.estimator;
    this.codec.value = s.codec;
    for (const [key, input] of this.numbers) input.value = String(s[key]);
    if ("ensembles" in s.target_quality) {
      this.qualityKind.value = "ensembles";
      this.qualityValue.value = String(s.target_quality.ensembles);
    } else {
      this.qualityKind.value = "psnr_db";
      this.qualityValue.value = String(s.target_quality.psnr_db);
    }
  }
}
