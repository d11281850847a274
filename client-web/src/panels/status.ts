// Connection status, dataset picker and the errors the server reports, shown in the page.
import type { ConnectionStatus } from "../connection.js";
import type { DatasetDescription, ErrorReply } from "../protocol.js";
import { el } from "./dom.js";

/** Errors kept on screen; older ones scroll away. */
const MAX_ERRORS = 5;

export class StatusBar {
  readonly element: HTMLElement;
  private readonly indicator: HTMLElement;
  private readonly detail: HTMLElement;
  private readonly session: HTMLElement;
  readonly datasetSelect: HTMLSelectElement;
  private readonly errors: HTMLElement;

  constructor(onDataset: (name: string) => void) {
    this.indicator = el("span", { id: "connection-status", className: "status connecting", textContent: "connecting" });
    this.detail = el("span", { className: "detail" });
    this.session = el("span", { id: "session", className: "detail" });
    this.datasetSelect = el("select", { id: "dataset", title: "dataset" });
    this.datasetSelect.addEventListener("change", () => onDataset(this.datasetSelect.value));
    this.errors = el("div", { id: "errors", role: "alert" });
    this.element = el("header", { className: "bar" },
      el("strong", { textContent: "APBR" }), this.indicator, this.detail,
      el("label", {}, "dataset ", this.datasetSelect), this.session);
  }

  get errorList(): HTMLElement { return this.errors; }

  setStatus(status: ConnectionStatus, detail: string): void {
    this.indicator.className = `status ${status}`;
    this.indicator.textContent = status;
    this.detail.textContent = status === "connected" ? "" : detail;
  }

  setSession(text: string): void { this.session.textContent = text; }

  setDatasets(list: DatasetDescription[], selected: string | null): void {
    this.datasetSelect.replaceChildren(...list.map((d) => el("option", {
      value: d.name, textContent: d.name, title: `${d.description} ${d.dims.join("×")}, ${d.steps} steps, fields ${d.fields.map((f) => f.name).join(", ")}`,
    })));
    if (selected) this.datasetSelect.value = selected;
  }

  selectDataset(name: string): void { this.datasetSelect.value = name; }

  showError(error: Pick<ErrorReply, "code" | "message" | "fatal">): void {
    const close = el("button", { type: "button", className: "close", textContent: "×", title: "dismiss" });
    const item = el("div", { className: error.fatal ? "error fatal" : "error" },
      el("code", { textContent: error.code }), ` ${error.message}`, close);
    close.addEventListener("click", () => item.remove());
    this.errors.prepend(item);
    while (this.errors.childElementCount > MAX_ERRORS) this.errors.lastElementChild?.remove();
  }
}
