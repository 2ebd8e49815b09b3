// Validate one glTF 2.0 file (.glb or .gltf) with the Khronos glTF validator and print its report
// as JSON on stdout.
//
// Usage: node .ci/node/validate_gltf.mjs FILE
// Exit codes: 0 the report was produced (read issues.numErrors for the verdict),
//             2 bad usage, unreadable file, or the validator rejected the input outright.
// External resources (a .gltf's separate .bin and images) are resolved next to FILE.
import { readFile } from "node:fs/promises";
import path from "node:path";
import * as validator from "gltf-validator";

async function main(argv) {
    if (argv.length !== 1) {
        process.stderr.write("usage: node validate_gltf.mjs FILE\n");
        return 2;
    }
    const file = path.resolve(argv[0]);
    let bytes;
    try {
        bytes = new Uint8Array(await readFile(file));
    } catch (err) {
        process.stderr.write(`${file}: cannot read: ${err.message}\n`);
        return 2;
    }
    const folder = path.dirname(file);
    let report;
    try {
        report = await validator.validateBytes(bytes, {
            uri: path.basename(file),
            maxIssues: 0,
            writeTimestamp: false,
            externalResourceFunction: async (uri) =>
                new Uint8Array(await readFile(path.resolve(folder, decodeURIComponent(uri)))),
        });
    } catch (err) {
        process.stderr.write(`${file}: the glTF validator rejected the file: ${err}\n`);
        return 2;
    }
    process.stdout.write(JSON.stringify(report, null, 2) + "\n");
    return 0;
}

process.exitCode = await main(process.argv.slice(2));
