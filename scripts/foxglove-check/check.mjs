#!/usr/bin/env node
// The browser check: opens lfrl's MCAP files in a Lichtblick web build (the open-source fork of
// Foxglove Studio) in headless Chromium, with the repo's layout, seeks to three times, takes
// screenshots and fails on any alert in the viewer's list or a panel left blank.
//
//   node check.mjs --app DIR [--layout FILE] [--out DIR] FILE.mcap...
//
// DIR is a built Lichtblick web app (the folder holding its index.html). The app, the files and
// the layout are served on 127.0.0.1 on a free port; the server and the browser stop when the
// check ends (or after --timeout seconds a file, whatever happens). Exit code 0: every file
// passed; 1: some file failed (the reasons are printed and written to OUT/report.json); 2: the
// check could not run. See README.md beside this file.

import fs from "node:fs";
import fsp from "node:fs/promises";
import http from "node:http";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { parseArgs } from "node:util";

import { McapIndexedReader } from "@mcap/core";
import { PNG } from "pngjs";
import puppeteer from "puppeteer-core";

const here = path.dirname(fileURLToPath(import.meta.url));

const USAGE = `usage: node check.mjs --app DIR [options] FILE.mcap...

  --app DIR         a built Lichtblick web app (its index.html is in DIR)
  --layout FILE     the layout to open the files with [default: examples/foxglove-layout.json]
  --out DIR         screenshots and report.json [default: foxglove-check-out]
  --chromium PATH   the browser [default: $CHROMIUM or /usr/bin/chromium]
  --seek LIST       where to seek, as quantiles of the /q messages' times [default: 0.2,0.5,0.85]
  --timeout SECS    give up on a file after this long [default: 240]
  --settle SECS     wait this long after each seek before the screenshot [default: 4]
`;

function fail(message) {
  console.error(`foxglove-check: ${message}`);
  process.exit(2);
}

let opts;
try {
  opts = parseArgs({
    allowPositionals: true,
    options: {
      app: { type: "string" },
      layout: { type: "string", default: path.resolve(here, "../../examples/foxglove-layout.json") },
      out: { type: "string", default: "foxglove-check-out" },
      chromium: { type: "string", default: process.env.CHROMIUM ?? "/usr/bin/chromium" },
      seek: { type: "string", default: "0.2,0.5,0.85" },
      timeout: { type: "string", default: "240" },
      settle: { type: "string", default: "4" },
      help: { type: "boolean", short: "h" },
    },
  });
} catch (err) {
  fail(`${err.message}\n${USAGE}`);
}
if (opts.values.help) {
  process.stdout.write(USAGE);
  process.exit(0);
}
const { values: args, positionals: files } = opts;
if (args.app === undefined) fail(`--app is required\n${USAGE}`);
if (files.length === 0) fail(`no MCAP file given\n${USAGE}`);
if (!fs.existsSync(path.join(args.app, "index.html"))) {
  fail(`${args.app} holds no index.html: give the built web app (Lichtblick's web/.webpack)`);
}
for (const f of [args.layout, args.chromium, ...files]) {
  if (!fs.existsSync(f)) fail(`${f} does not exist`);
}
const seekQuantiles = args.seek.split(",").map(Number);
if (seekQuantiles.some((q) => !(q >= 0 && q <= 1))) fail(`--seek takes quantiles in 0..1, got ${args.seek}`);
const timeoutMs = Number(args.timeout) * 1000;
const settleMs = Number(args.settle) * 1000;

// The layout's panels, as the check finds them (`data-testid="panel-mouseenter-container ID"`).
const layout = JSON.parse(fs.readFileSync(args.layout, "utf8"));
const panelIds = Object.keys(layout.configById ?? {});
const panelOf = (type) => panelIds.find((id) => id.startsWith(`${type}!`));

// ---------------------------------------------------------------------------------------------
// The file's timeline, from its summary and message indexes (no chunk is decompressed).

async function timeline(file) {
  const handle = await fsp.open(file, "r");
  try {
    const { size } = await handle.stat();
    const readable = {
      size: async () => BigInt(size),
      read: async (offset, length) => {
        const buf = Buffer.alloc(Number(length));
        await handle.read(buf, 0, buf.length, Number(offset));
        return new Uint8Array(buf.buffer, buf.byteOffset, buf.length);
      },
    };
    const reader = await McapIndexedReader.Initialize({ readable });
    const start = reader.statistics?.messageStartTime ?? 0n;
    const end = reader.statistics?.messageEndTime ?? 0n;
    const topics = new Map([...reader.channelsById.values()].map((c) => [c.topic, c.id]));
    const times = new Map();
    for (const [topic, id] of topics) {
      const list = [];
      for (const chunk of reader.chunkIndexes) {
        const offset = chunk.messageIndexOffsets.get(id);
        if (offset === undefined) continue;
        // MessageIndex record: opcode u8, length u64, channel id u16, then a u32-prefixed array
        // of (log time u64, offset u64).
        const head = await readable.read(offset, 15n);
        const view = new DataView(head.buffer, head.byteOffset, head.byteLength);
        const bytes = view.getUint32(11, true);
        const body = await readable.read(offset + 15n, BigInt(bytes));
        const bv = new DataView(body.buffer, body.byteOffset, body.byteLength);
        for (let i = 0; i + 16 <= bytes; i += 16) list.push(bv.getBigUint64(i, true));
      }
      list.sort((a, b) => (a < b ? -1 : a > b ? 1 : 0));
      times.set(topic, list);
    }
    return { start, end, times };
  } finally {
    await handle.close();
  }
}

// ---------------------------------------------------------------------------------------------
// The server: the app, the files and the layout on 127.0.0.1, with HTTP range requests (the
// remote-file data source needs them) and the cross-origin isolation headers the app expects.

const MIME = {
  ".html": "text/html; charset=utf-8",
  ".js": "text/javascript; charset=utf-8",
  ".mjs": "text/javascript; charset=utf-8",
  ".css": "text/css; charset=utf-8",
  ".json": "application/json",
  ".map": "application/json",
  ".wasm": "application/wasm",
  ".png": "image/png",
  ".svg": "image/svg+xml",
  ".ico": "image/x-icon",
  ".woff": "font/woff",
  ".woff2": "font/woff2",
  ".ttf": "font/ttf",
  ".mcap": "application/octet-stream",
  ".webmanifest": "application/manifest+json",
};

function serve(routes, appDir) {
  const server = http.createServer((req, res) => {
    const url = new URL(req.url, "http://127.0.0.1");
    let file = routes.get(url.pathname);
    if (file === undefined) {
      const rel = path.normalize(decodeURIComponent(url.pathname)).replace(/^(\.\.[/\\])+/, "");
      file = path.join(appDir, rel === "/" ? "index.html" : rel);
      if (!file.startsWith(path.resolve(appDir))) file = undefined;
    }
    let stat;
    try {
      stat = file && fs.statSync(file);
    } catch {
      stat = undefined;
    }
    if (!stat || !stat.isFile()) {
      res.writeHead(404).end();
      return;
    }
    const headers = {
      "content-type": MIME[path.extname(file)] ?? "application/octet-stream",
      "accept-ranges": "bytes",
      "cache-control": "no-store",
      "cross-origin-opener-policy": "same-origin",
      "cross-origin-embedder-policy": "credentialless",
      "cross-origin-resource-policy": "same-origin",
    };
    let first = 0;
    let last = stat.size - 1;
    let status = 200;
    const range = /^bytes=(\d*)-(\d*)$/.exec(req.headers.range ?? "");
    if (range) {
      if (range[1] === "") {
        first = Math.max(0, stat.size - Number(range[2]));
      } else {
        first = Number(range[1]);
        if (range[2] !== "") last = Math.min(last, Number(range[2]));
      }
      if (first > last) {
        res.writeHead(416, { "content-range": `bytes */${stat.size}` }).end();
        return;
      }
      status = 206;
      headers["content-range"] = `bytes ${first}-${last}/${stat.size}`;
    }
    headers["content-length"] = String(last - first + 1);
    res.writeHead(status, headers);
    if (req.method === "HEAD") {
      res.end();
      return;
    }
    const stream = fs.createReadStream(file, { start: first, end: last });
    stream.on("error", () => res.destroy());
    res.on("close", () => stream.destroy());
    stream.pipe(res);
  });
  return new Promise((resolve, reject) => {
    server.once("error", reject);
    server.listen(0, "127.0.0.1", () => resolve(server));
  });
}

// ---------------------------------------------------------------------------------------------
// What a screenshot shows: pixel counts inside a panel's box.

function decode(png) {
  return PNG.sync.read(png);
}

// A pixel of a drawn series or band: clearly coloured, not a grey of axes, grids and text.
const isColoured = (r, g, b) => {
  const max = Math.max(r, g, b);
  return max >= 80 && max - Math.min(r, g, b) >= 60;
};
// A pixel of a wall: lfrl draws walls grey-blue (0.55, 0.55, 0.6), lit by the 3D panel.
const isWall = (r, g, b) => {
  const max = Math.max(r, g, b);
  return max >= 95 && max <= 225 && b >= r - 4 && b - r <= 30 && Math.abs(r - g) <= 10;
};
// The robot: a blue disc (0.1, 0.4, 0.9, alpha 0.8), drawn about (36, 92, 198); the laser's
// turbo colours and the path's gradient stay off this narrow box.
const isRobot = (r, g, b) => Math.abs(r - 36) <= 14 && Math.abs(g - 92) <= 14 && Math.abs(b - 198) <= 14;

function measure(img, box, test, holes = []) {
  const x0 = Math.max(0, Math.round(box.x));
  const y0 = Math.max(0, Math.round(box.y));
  const x1 = Math.min(img.width, Math.round(box.x + box.width));
  const y1 = Math.min(img.height, Math.round(box.y + box.height));
  const columns = new Uint8Array(Math.max(0, x1 - x0));
  const rows = new Uint8Array(Math.max(0, y1 - y0));
  let count = 0;
  for (let y = y0; y < y1; y++) {
    for (let x = x0; x < x1; x++) {
      if (holes.some((h) => x >= h.x && x < h.x + h.width && y >= h.y && y < h.y + h.height)) continue;
      const i = (y * img.width + x) * 4;
      if (test(img.data[i], img.data[i + 1], img.data[i + 2])) {
        count++;
        columns[x - x0] = 1;
        rows[y - y0] = 1;
      }
    }
  }
  const spanOf = (marks) => {
    const first = marks.indexOf(1);
    return first < 0 ? 0 : (marks.lastIndexOf(1) - first + 1) / marks.length;
  };
  return {
    pixels: count,
    share: count / Math.max(1, (x1 - x0) * (y1 - y0)),
    columns: columns.reduce((a, b) => a + b, 0) / Math.max(1, columns.length),
    width: spanOf(columns),
    height: spanOf(rows),
  };
}

// ---------------------------------------------------------------------------------------------
// The page.

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function panelBox(page, id, part) {
  return page.evaluate(
    (id, part) => {
      const root = document.querySelector(`[data-testid~="${CSS.escape(id)}"]`);
      if (!root) return undefined;
      // The drawing itself: the largest canvas (3D, Plot, State Transitions), without the toolbar.
      let el = root;
      if (part === "canvas") {
        const canvases = [...root.querySelectorAll("canvas")];
        const area = (c) => c.getBoundingClientRect().width * c.getBoundingClientRect().height;
        canvases.sort((a, b) => area(b) - area(a));
        if (canvases[0] && area(canvases[0]) > 0) el = canvases[0];
      }
      const r = el.getBoundingClientRect();
      const rootRect = root.getBoundingClientRect();
      // A Plot's floating legend lies over its canvas, with a swatch of each series' colour (a
      // checkbox) and maybe an error icon beside each name: the box around all of them is left out.
      const labels = [...root.querySelectorAll('[data-testid="plot-legend-row-path-label"]')];
      const parts = labels.flatMap((l) => [l, ...(l.parentElement?.querySelectorAll("svg") ?? [])]);
      parts.push(...root.querySelectorAll(".MuiCheckbox-root"));
      const rects = parts.map((e) => e.getBoundingClientRect()).filter((b) => b.width > 0 && b.height > 0);
      const holes = rects.length === 0 ? [] : [(() => {
        const x0 = Math.min(...rects.map((b) => b.left)) - 8;
        const y0 = Math.min(...rects.map((b) => b.top)) - 8;
        const x1 = Math.max(...rects.map((b) => b.right)) + 8;
        const y1 = Math.max(...rects.map((b) => b.bottom)) + 8;
        return { x: x0, y: y0, width: x1 - x0, height: y1 - y0 };
      })()];
      // Leave out the panel's toolbar (about 30 px) when measuring the whole panel.
      const top = el === root ? r.y + 32 : Math.max(r.y, rootRect.y + 30);
      return { x: r.x, y: top, width: r.width, height: r.bottom - top, holes };
    },
    id,
    part,
  );
}

async function openSidebarTab(page, testId) {
  const open = await page.$('[data-testid="sidebar-left"]');
  if (!open) {
    await page.click('[data-testid="left-sidebar-button"]');
    await page.waitForSelector('[data-testid="sidebar-left"]', { timeout: 10000 });
  }
  await page.click(`[data-testid="${testId}"]`);
  await sleep(800);
}

async function closeSidebar(page) {
  if (await page.$('[data-testid="sidebar-left"]')) {
    await page.click('[data-testid="left-sidebar-button"]');
    await sleep(800);
  }
}

// The viewer's problems list: the left sidebar's Alerts tab.
async function readAlerts(page) {
  await openSidebarTab(page, "alerts-left");
  const found = await page.evaluate(() => {
    const bar = document.querySelector('[data-testid="sidebar-left"]');
    if (!bar) return { error: "no left sidebar" };
    const text = bar.innerText;
    const summaries = [...bar.querySelectorAll(".MuiAccordionSummary-root")];
    const alerts = summaries.map((s) => {
      const details = s.closest(".MuiAccordion-root")?.querySelector(".MuiAccordionDetails-root");
      // The icon's colour says the severity (theme palette: red error, orange warning, blue info).
      const fill = s.querySelector("svg [fill]")?.getAttribute("fill") ?? "";
      const rgb = /^#([0-9a-f]{2})([0-9a-f]{2})([0-9a-f]{2})/i.exec(fill)?.slice(1).map((h) => parseInt(h, 16));
      const severity = !rgb ? "" : rgb[2] > rgb[0] ? "info" : rgb[1] > 100 ? "warn" : "error";
      return {
        severity,
        message: s.getAttribute("title") ?? s.innerText,
        details: details?.innerText?.slice(0, 600) ?? "",
      };
    });
    const badge = document
      .querySelector('[data-testid="alerts-left"] .MuiBadge-badge')
      ?.textContent?.trim();
    return { empty: /No alerts found/.test(text), alerts, badge: badge ?? "" };
  });
  return found;
}

async function playbackTime(page) {
  return page
    .$eval('[data-testid="PlaybackTime-text"]', (el) => el.querySelector("input")?.value ?? el.textContent)
    .catch(() => "?");
}

async function seekTo(page, fraction) {
  const slider = await page.$('[data-testid="playback-slider"]');
  if (!slider) throw new Error("no playback slider");
  const b = await slider.boundingBox();
  const x = b.x + Math.min(b.width - 1, Math.max(0, fraction * b.width));
  await page.mouse.move(x, b.y + b.height / 2);
  await page.mouse.down();
  await page.mouse.up();
  await page.mouse.move(b.x + b.width / 2, b.y - 200); // away, so no hover tooltip covers a panel
}

async function checkFile(browser, base, file, index, outDir) {
  const stem = path.basename(file).replace(/\.mcap$/, "");
  const problems = [];
  const shots = [];
  const consoleErrors = [];
  const tl = await timeline(file);
  const q = tl.times.get("/q") ?? [];
  if (q.length === 0) problems.push("the file has no /q messages to seek to");
  const span = Number(tl.end - tl.start) || 1;

  const page = await browser.newPage();
  page.on("console", (m) => {
    if (m.type() === "error") consoleErrors.push(m.text().slice(0, 300));
  });
  page.on("pageerror", (e) => consoleErrors.push(`page error: ${String(e.message).slice(0, 300)}`));
  const dataUrl = `${base}/data/${index}/${encodeURIComponent(path.basename(file))}`;
  const layoutUrl = `${base}/layout/${encodeURIComponent(path.basename(args.layout))}`;
  const url = `${base}/?ds=remote-file&ds.url=${encodeURIComponent(dataUrl)}&layoutUrl=${encodeURIComponent(layoutUrl)}`;
  await page.goto(url, { waitUntil: "domcontentloaded" });

  // Loaded: the play button is enabled, the layout's panels are on the page, and the whole file
  // is read (the progress plot under the timeline is gone).
  await page.waitForSelector('[data-testid="play-button"]:not([disabled])', { timeout: 90000 });
  for (const id of panelIds) {
    await page
      .waitForSelector(`[data-testid~="${id}"]`, { timeout: 30000 })
      .catch(() => problems.push(`panel ${id} of the layout is not on the page`));
  }
  await page
    .waitForSelector('[data-testid="progress-plot"]', { hidden: true, timeout: 60000 })
    .catch(() => problems.push("the file did not finish loading in 60 s"));
  await sleep(1500);

  const before = await readAlerts(page);
  await closeSidebar(page);

  const plots = panelIds.filter((id) => id.startsWith("Plot!"));
  const states = panelIds.filter((id) => id.startsWith("StateTransitions!"));
  const scene = panelOf("3D");
  const seeks = [];
  for (const [k, quantile] of seekQuantiles.entries()) {
    const target = q.length ? q[Math.min(q.length - 1, Math.floor(quantile * (q.length - 1)))] : tl.start;
    const fraction = Number(target - tl.start) / span;
    await seekTo(page, fraction);
    await sleep(settleMs);
    const shotPath = path.join(outDir, `${stem}-seek${k + 1}.png`);
    const png = await page.screenshot({ path: shotPath, type: "png" });
    shots.push(shotPath);
    const img = decode(png);
    const seek = {
      quantile,
      target_s: Number(target - tl.start) / 1e9,
      shown: await playbackTime(page),
      screenshot: shotPath,
      panels: {},
    };
    for (const id of [...plots, ...states]) {
      const box = await panelBox(page, id, "canvas");
      if (!box || !(box.width > 0 && box.height > 0)) {
        problems.push(`seek ${k + 1}: ${id} is not on the page`);
        continue;
      }
      const m = measure(img, box, isColoured, box.holes);
      seek.panels[id] = m;
      // Drawn: coloured pixels outside the legend, at least a point's worth (a rollout file's
      // return plot has one point); State Transitions' bands are much larger.
      const least = id.startsWith("Plot!") ? 4 : 200;
      if (m.pixels < least) {
        problems.push(`seek ${k + 1} (${seek.shown}): ${id} is not drawn (${m.pixels} coloured pixels outside its legend)`);
      }
    }
    if (scene) {
      const box = await panelBox(page, scene, "canvas");
      if (!box || !(box.width > 0 && box.height > 0)) {
        problems.push(`seek ${k + 1}: ${scene} is not on the page`);
      } else {
        const walls = measure(img, box, isWall);
        const robot = measure(img, box, isRobot);
        seek.panels[scene] = { walls, robot };
        if (walls.share < 0.003 || walls.width < 0.5 || walls.height < 0.5) {
          problems.push(
            `seek ${k + 1} (${seek.shown}): ${scene} does not show the full arena (wall pixels ${(100 * walls.share).toFixed(2)}%, across ${(100 * walls.width).toFixed(0)}% x ${(100 * walls.height).toFixed(0)}%)`,
          );
        }
        if (robot.pixels < 60) problems.push(`seek ${k + 1} (${seek.shown}): ${scene} shows no robot`);
      }
    }
    seeks.push(seek);
  }

  const after = await readAlerts(page);
  const alertsShot = path.join(outDir, `${stem}-alerts.png`);
  await page.screenshot({ path: alertsShot, type: "png" });
  shots.push(alertsShot);
  const alerts = new Map();
  for (const a of [...(before.alerts ?? []), ...(after.alerts ?? [])]) alerts.set(a.message, a);
  for (const a of alerts.values()) problems.push(`alert${a.severity ? ` (${a.severity})` : ""}: ${a.message}${a.details ? ` (${a.details.replace(/\s+/g, " ").trim()})` : ""}`);
  if (alerts.size === 0 && !(before.empty && after.empty)) {
    problems.push(`the alerts list could not be read (badge "${after.badge}")`);
  }
  await page.close();
  return { file, ok: problems.length === 0, problems, alerts: [...alerts.values()], seeks, screenshots: shots, console_errors: consoleErrors };
}

// ---------------------------------------------------------------------------------------------

async function main() {
  await fsp.mkdir(args.out, { recursive: true });
  const routes = new Map();
  files.forEach((f, i) => routes.set(`/data/${i}/${encodeURIComponent(path.basename(f))}`, path.resolve(f)));
  routes.set(`/layout/${encodeURIComponent(path.basename(args.layout))}`, path.resolve(args.layout));
  const server = await serve(routes, path.resolve(args.app));
  const base = `http://127.0.0.1:${server.address().port}`;
  console.log(`serving ${args.app} and ${files.length} file(s) on ${base}`);

  const profile = await fsp.mkdtemp(path.join(os.tmpdir(), "foxglove-check-"));
  const launchArgs = [
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--window-size=1600,1000",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-extensions",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
  ];
  if (process.getuid?.() === 0) launchArgs.push("--no-sandbox");
  let browser;
  const results = [];
  try {
    browser = await puppeteer.launch({
      executablePath: args.chromium,
      headless: true,
      args: launchArgs,
      userDataDir: profile,
      defaultViewport: { width: 1600, height: 1000 },
      protocolTimeout: timeoutMs,
    });
    for (const [i, file] of files.entries()) {
      // A fresh context a file, so no layout or cache carries over from the one before.
      const context = await browser.createBrowserContext();
      let result;
      let timer;
      try {
        result = await Promise.race([
          checkFile(context, base, file, i, args.out),
          new Promise((_, reject) => {
            timer = setTimeout(() => reject(new Error(`timed out after ${args.timeout} s`)), timeoutMs);
          }),
        ]);
      } catch (err) {
        const shot = path.join(args.out, `${path.basename(file).replace(/\.mcap$/, "")}-error.png`);
        const pages = await context.pages().catch(() => []);
        if (pages[0]) await pages[0].screenshot({ path: shot }).catch(() => {});
        result = { file, ok: false, problems: [`the check broke: ${err.message}`], screenshots: [shot] };
      } finally {
        clearTimeout(timer);
        await context.close().catch(() => {});
      }
      results.push(result);
      console.log(`${result.ok ? "PASS" : "FAIL"} ${file}`);
      for (const s of result.seeks ?? []) {
        const p = Object.entries(s.panels)
          .map(([id, m]) => (m.walls ? `${id} walls ${(100 * m.walls.share).toFixed(1)}% robot ${m.robot.pixels}px` : `${id} ${m.pixels}px over ${(100 * m.columns).toFixed(0)}% of columns`))
          .join(", ");
        console.log(`  seek to ${s.target_s.toFixed(1)} s (shows ${s.shown}): ${p}`);
      }
      for (const p of result.problems) console.log(`  - ${p}`);
      for (const s of result.screenshots ?? []) console.log(`  screenshot ${s}`);
      if (result.console_errors?.length) console.log(`  (${result.console_errors.length} console errors, in report.json)`);
    }
  } finally {
    await browser?.close().catch(() => {});
    server.closeAllConnections?.();
    server.close();
    await fsp.rm(profile, { recursive: true, force: true }).catch(() => {});
  }
  await fsp.writeFile(path.join(args.out, "report.json"), JSON.stringify(results, null, 2) + "\n");
  const failed = results.filter((r) => !r.ok).length;
  console.log(`${results.length - failed} passed, ${failed} failed`);
  process.exit(failed === 0 ? 0 : 1);
}

// However the check ends, nothing it started outlives it.
const guard = setTimeout(() => {
  console.error("foxglove-check: overall time limit reached");
  process.exit(2);
}, timeoutMs * (files.length + 1));
guard.unref();

main().catch((err) => {
  console.error(`foxglove-check: ${err.stack ?? err}`);
  process.exit(2);
});
