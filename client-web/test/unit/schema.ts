// The protocol's JSON Schema compiled with Ajv (draft 2020-12), with its three entry points.
import { readFileSync } from "node:fs";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { Ajv2020 } from "ajv/dist/2020.js";

const here = dirname(fileURLToPath(import.meta.url));
export const schemaDir = resolve(here, "..", "..", "..", "protocol", "schema");
const schema = JSON.parse(readFileSync(join(schemaDir, "protocol.schema.json"), "utf8"));

const ajv = new Ajv2020({ allErrors: true, strict: false });
ajv.addSchema(schema);

function entry(name: string) {
  const validate = ajv.getSchema(`${schema.$id}#/$defs/${name}`);
  if (!validate) throw new Error(`schema has no $defs/${name}`);
  return (value: unknown): string | null => (validate(value) ? null : ajv.errorsText(validate.errors));
}

export const validateClientMessage = entry("client_message");
export const validateServerMessage = entry("server_message");
export const validateFrameHeader = entry("frame_header");
