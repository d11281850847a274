// Time: a slider over the steps, play/pause, rate and loop. While playing, the slider follows the
// step of the frames shown instead of the user.
import type { DatasetDescription, PlaybackState } from "../protocol.js";
import { el } from "./dom.js";

export class TimePanel {
  readonly element: HTMLElement;
  private readonly slider: HTMLInputElement;
  private readonly label: HTMLElement;
  private readonly playButton: HTMLButtonElement;
  private readonly rate: HTMLInputElement;
  private readonly loop: HTMLInputElement;
  private state: PlaybackState = { step: 0, play: false, rate: 10, loop: true };
  private timeValues: number[] = [0];
  private dragging = false;

  constructor(private readonly onChange: (update: Partial<PlaybackState>) => void) {
    this.slider = el("input", { type: "range", id: "time-step", min: "0", max: "0", step: "1", value: "0" });
    this.label = el("span", { id: "time-label", className: "value" });
    this.playButton = el("button", { type: "button", id: "time-play", textContent: "play" });
    this.rate = el("input", { type: "number", id: "time-rate", min: "0.1", max: "1000", step: "0.5", value: "10", title: "steps per second" });
    this.loop = el("input", { type: "checkbox", id: "time-loop", checked: true });
    this.slider.addEventListener("pointerdown", () => { this.dragging = true; });
    this.slider.addEventListener("pointerup", () => { this.dragging = false; });
    this.slider.addEventListener("input", () => {
      this.state.step = Number(this.slider.value);
      this.showLabel();
      this.onChange({ step: this.state.step });
    });
    this.playButton.addEventListener("click", () => this.togglePlay());
    this.rate.addEventListener("change", () => {
      const rate = Number(this.rate.value);
      if (!(rate > 0 && rate <= 1000)) { this.rate.value = String(this.state.rate); return; }
      this.state.rate = rate;
      this.onChange({ rate });
    });
    this.loop.addEventListener("change", () => { this.state.loop = this.loop.checked; this.onChange({ loop: this.state.loop }); });
    this.element = el("section", { className: "panel", id: "time-panel" },
      el("h2", { textContent: "Time" }),
      el("div", { className: "row" }, this.slider, this.label),
      el("div", { className: "row" }, this.playButton,
        el("label", {}, "rate ", this.rate, " steps/s"), el("label", {}, this.loop, " loop")));
  }

  get playback(): PlaybackState { return { ...this.state }; }

  setDataset(dataset: DatasetDescription, state: PlaybackState): void {
    this.timeValues = dataset.time_values.length ? dataset.time_values : [0];
    this.slider.max = String(Math.max(0, dataset.steps - 1));
    this.slider.disabled = dataset.steps <= 1;
    this.playButton.disabled = dataset.steps <= 1;
    this.setState(state);
  }

  setState(state: PlaybackState): void {
    this.state = { ...state };
    this.slider.value = String(state.step);
    this.rate.value = String(state.rate);
    this.loop.checked = state.loop;
    this.playButton.textContent = state.play ? "pause" : "play";
    this.showLabel();
  }

  /**
   * The step of a frame that shows the newest time request: while playing the server advances
   * time on its own, and on pause it stops wherever playback was.
   */
  showStep(step: number): void {
    if (this.dragging || step === this.state.step) return;
    this.state.step = step;
    this.slider.value = String(step);
    this.showLabel();
  }

  togglePlay(): void {
    if (this.playButton.disabled) return;
    this.state.play = !this.state.play;
    this.playButton.textContent = this.state.play ? "pause" : "play";
    this.onChange({ play: this.state.play });
  }

  stepBy(delta: number): void {
    const max = Number(this.slider.max);
    const step = Math.min(max, Math.max(0, this.state.step + delta));
    if (step === this.state.step) return;
    this.state.step = step;
    this.slider.value = String(step);
    this.showLabel();
    this.onChange({ step });
  }

  private showLabel(): void {
    const t = this.timeValues[this.state.step];
    this.label.textContent = `step ${this.state.step} / ${this.slider.max}` + (t !== undefined ? `  (t = ${t})` : "");
  }
}
