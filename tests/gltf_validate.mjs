// Validate a .glb/.gltf with the Khronos glTF validator (npm gltf-validator, installed by `npm ci` at the repo
// root). Usage: node tests/gltf_validate.mjs FILE. Prints the validator's JSON report; exit 0 if it has no
// errors, 1 if it has errors, 2 if it could not run.
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const file = process.argv[2];
if (!file) {
  console.error("usage: node tests/gltf_validate.mjs FILE");
  process.exit(2);
}
const validator = require("gltf-validator");
try {
  const report = await validator.validateBytes(new Uint8Array(readFileSync(file)), { uri: file, maxIssues: 100 });
  console.log(JSON.stringify(report));
  process.exit(report.issues.numErrors > 0 ? 1 : 0);
} catch (err) {
  console.error(String(err));
  process.exit(2);
}
