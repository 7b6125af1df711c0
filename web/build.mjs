// Build the served dashboard folder web/dist/ (git-ignored): the page sources from web/src/ plus
// the vendored uPlot files from node_modules (installed by `npm ci` from package-lock.json).
// No bundler: the page is plain ES modules.  `node build.mjs --check` only verifies the inputs.
import { cpSync, existsSync, mkdirSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const src = join(here, "src");
const dist = join(here, "dist");
const vendorFiles = [
  ["node_modules/uplot/dist/uPlot.iife.min.js", "vendor/uPlot.iife.min.js"],
  ["node_modules/uplot/dist/uPlot.min.css", "vendor/uPlot.min.css"],
  ["node_modules/uplot/LICENSE", "vendor/uPlot.LICENSE.txt"],
];

function fail(msg) {
  console.error(`web build: ${msg}`);
  process.exit(1);
}

for (const [from] of vendorFiles) {
  if (!existsSync(join(here, from))) fail(`${from} is missing: run \`npm ci\` in web/ first`);
}
if (!existsSync(join(src, "index.html"))) fail("src/index.html is missing");
if (process.argv.includes("--check")) process.exit(0);

rmSync(dist, { recursive: true, force: true });
mkdirSync(join(dist, "vendor"), { recursive: true });
cpSync(src, dist, { recursive: true });
for (const [from, to] of vendorFiles) cpSync(join(here, from), join(dist, to));
const version = JSON.parse(readFileSync(join(here, "node_modules/uplot/package.json"), "utf8")).version;
writeFileSync(
  join(dist, "build.json"),
  JSON.stringify({ built: new Date().toISOString(), uplot: version }, null, 1) + "\n",
);
console.log(`web build: wrote ${dist} (uPlot ${version})`);
