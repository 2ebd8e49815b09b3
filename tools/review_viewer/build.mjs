// Bundle viewer.js (three.js, GLTFLoader, OrbitControls) into one minified classic script and
// copy three.js's licence beside it: `npm ci && npm run build` in tools/review_viewer.
// `node build.mjs DIR` writes to DIR instead (CI rebuilds into a temporary folder and compares).
import { build } from 'esbuild';
import { copyFileSync, readFileSync } from 'node:fs';

const out = process.argv[2] || '../../pipeline/delivery/web';
const three = JSON.parse(readFileSync('node_modules/three/package.json', 'utf8')).version;
await build({
  entryPoints: ['viewer.js'],
  bundle: true,
  minify: true,
  format: 'iife',
  target: 'es2020',
  legalComments: 'none',
  banner: { js: `/* ganhead review viewer: three.js ${three} (MIT, see THREE_LICENSE.txt), bundled by tools/review_viewer */` },
  outfile: `${out}/viewer.bundle.js`,
});
copyFileSync('node_modules/three/LICENSE', `${out}/THREE_LICENSE.txt`);
console.log(`built ${out}/viewer.bundle.js with three ${three}`);
