// Validates GLB files with the Khronos glTF validator and prints one JSON line per file:
// {"file", "errors", "warnings", "infos", "messages": [the first errors and warnings]}.
// Exit status 1 when any file has an error. Usage: node validate.mjs FILE.glb [FILE.glb ...]
import { readFile } from 'node:fs/promises';
import validator from 'gltf-validator';

let failed = false;
for (const file of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, { maxIssues: 200, writeTimestamp: false });
  const messages = report.issues.messages
    .filter((m) => m.severity <= 1)
    .slice(0, 20)
    .map((m) => `${m.severity === 0 ? 'error' : 'warning'} ${m.code} at ${m.pointer ?? ''}: ${m.message}`);
  console.log(JSON.stringify({ file, errors: report.issues.numErrors, warnings: report.issues.numWarnings, infos: report.issues.numInfos, messages }));
  if (report.issues.numErrors > 0) failed = true;
}
process.exit(failed ? 1 : 0);
