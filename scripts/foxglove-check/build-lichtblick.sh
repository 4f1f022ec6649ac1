#!/usr/bin/env bash
# Builds Lichtblick's web app (the MPL-2.0 fork of Foxglove Studio) from its sources at the
# commit the browser check was last run against, with its npm dependencies, outside this repo.
# usage: scripts/foxglove-check/build-lichtblick.sh DEST [GIT_URL_OR_DIR]
# then:  node scripts/foxglove-check/check.mjs --app DEST/src/web/.webpack --out shots FILE.mcap..
# Needs git, Node 20 and npm; about 8 minutes and 6 GB of RAM on 2 cores.
set -euo pipefail
DEST=${1:?usage: build-lichtblick.sh DEST [GIT_URL_OR_DIR]}
SOURCE=${2:-https://github.com/lichtblick-suite/lichtblick.git}
COMMIT=66adecb99ca4363b1028c750919c9046609f5c85 # 1.28.1
mkdir -p "$DEST"
DEST=$(cd "$DEST" && pwd)
cd "$DEST"
[ -d src ] || git clone -q --no-checkout "$SOURCE" src
cd src
# Large test fixtures (.bag, .afdesign) are not needed for the web app.
git restore --source=$COMMIT -- ':/' ':!*.bag' ':!*.afdesign'
mkdir -p ../tools
(cd ../tools && { [ -f package.json ] || npm init -y >/dev/null; } && npm install --no-audit --no-fund @yarnpkg/cli-dist@4.17.0)
yarn() { node "$DEST/tools/node_modules/@yarnpkg/cli-dist/bin/yarn.js" "$@"; }
export YARN_IGNORE_PATH=1 YARN_NPM_REGISTRY_SERVER=https://registry.npmjs.org YARN_ENABLE_TELEMETRY=0 \
  YARN_ENABLE_GLOBAL_CACHE=0 YARN_ENABLE_IMMUTABLE_INSTALLS=false ELECTRON_SKIP_BINARY_DOWNLOAD=1 \
  PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 HUSKY=0 NODE_OPTIONS=--max-old-space-size=8192
# Five pinned packages are missing from the npm registry at this commit: the newest it has.
node -e '
const fs = require("fs");
const p = JSON.parse(fs.readFileSync("package.json"));
p.resolutions = Object.assign(p.resolutions || {}, {
  "@lichtblick/tsconfig": "1.0.0", "@lichtblick/rosbag2-web": "1.0.0", "@lichtblick/rosbag2": "1.0.0",
  "@lichtblick/eslint-plugin": "1.0.4", "flatbuffers_reflection": "0.0.7" });
fs.writeFileSync("package.json", JSON.stringify(p, null, 2) + "\n");'
yarn install
# TypeScript 6 refuses @lichtblick/tsconfig 1.0.0's moduleResolution "node" without this.
node -e '
const fs = require("fs");
const f = "node_modules/@lichtblick/tsconfig/base.json";
let s = fs.readFileSync(f, "utf8");
if (!s.includes("ignoreDeprecations")) s = s.replace(/"compilerOptions": \{/, "\"compilerOptions\": {\n    \"ignoreDeprecations\": \"6.0\",");
fs.writeFileSync(f, s);'
yarn web:build:prod
echo "built: $DEST/src/web/.webpack"
