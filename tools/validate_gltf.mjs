// Validates a .glb/.gltf with the Khronos glTF validator (npm gltf-validator) and prints a JSON
// summary: {numErrors, numWarnings, numInfos, numHints, info, issues[]}.
// Usage: node tools/validate_gltf.mjs FILE [--max-issues N]
// Exit status: 0 when there are no errors, 1 when there are, 2 for usage or I/O problems.
import fs from "node:fs";
import path from "node:path";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const validator = require("gltf-validator");

const args = process.argv.slice(2);
const file = args.find((a) => !a.startsWith("--"));
const maxIdx = args.indexOf("--max-issues");
const maxIssues = maxIdx >= 0 ? Number(args[maxIdx + 1]) : 50;
if (!file) {
  console.error("usage: node tools/validate_gltf.mjs FILE [--max-issues N]");
  process.exit(2);
}

let bytes;
try {
  bytes = new Uint8Array(fs.readFileSync(file));
} catch (err) {
  console.error(`cannot read ${file}: ${err.message}`);
  process.exit(2);
}

// External buffers and images of a .gltf are read from beside it, so they are validated too.
const externalResourceFunction = (uri) =>
  new Promise((resolve, reject) => {
    fs.readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)), (err, data) =>
      err ? reject(err.toString()) : resolve(new Uint8Array(data)),
    );
  });

const report = await validator.validateBytes(bytes, {
  uri: path.basename(file),
  maxIssues,
  writeTimestamp: false,
  externalResourceFunction,
});
const summary = {
  file,
  validatorVersion: report.validatorVersion,
  numErrors: report.issues.numErrors,
  numWarnings: report.issues.numWarnings,
  numInfos: report.issues.numInfos,
  numHints: report.issues.numHints,
  info: report.info,
  issues: report.issues.messages.map((m) => ({
    code: m.code,
    severity: m.severity,
    message: m.message,
    pointer: m.pointer,
  })),
};
console.log(JSON.stringify(summary, null, 2));
process.exit(summary.numErrors > 0 ? 1 : 0);
