// The transfer-function presets of config/tf/, embedded by build.mjs at bundle time.
declare module "apbr:presets" {
  import type { PresetFile } from "./tf-model.js";
  const presets: Record<string, PresetFile>;
  export default presets;
}
