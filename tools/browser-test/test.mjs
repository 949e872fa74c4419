// Drives the operator page in headless Debian chromium: starts `pepper run` with a capture +
// probe graph (or the config given), checks that the live image updates, that the actions are
// refused without the token, that stop is accepted with it and shows as the operator's mode,
// and saves a screenshot. Usage: node test.mjs PEPPER_BIN OUT_DIR [CONFIG]
import { chromium } from "playwright-core";
import { spawn } from "node:child_process";
import { mkdtempSync, writeFileSync, mkdirSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { createInterface } from "node:readline";
import { createServer } from "node:net";

const [pepper, outDir, givenConfig] = process.argv.slice(2);
if (!pepper || !outDir) {
  console.error("usage: node test.mjs PEPPER_BIN OUT_DIR [CONFIG]");
  process.exit(2);
}
mkdirSync(outDir, { recursive: true });
const TOKEN = "browser-test-token-" + process.pid;
const work = mkdtempSync(join(tmpdir(), "pepper-browser-"));
const config = givenConfig ?? join(work, "config.toml");
// "sim" (default): the simulated world and hwio behind the emulators, so that stop is checked
// in the emulated arm; "capture": capture + probe only (no arm).
const graph = process.env.PEPPER_BROWSER_GRAPH ?? "sim";
const freePort = () => new Promise((resolve) => {
  const srv = createServer();
  srv.listen(0, "127.0.0.1", () => { const p = srv.address().port; srv.close(() => resolve(p)); });
});
if (!givenConfig) {
  const common = `
[ipc]
namespace = "browser${process.pid}"
[operator]
address = "127.0.0.1:0"
token = "${TOKEN}"
image_width_px = 640
`;
  const sim = `
[camera]
backend = "sim"
width = 640
height = 360
fps = 10
[arm]
controller_host = "127.0.0.1"
rpc_port = ${await freePort()}
state_port = ${await freePort()}
[effector]
device = "${join(work, "effector")}"
[sim]
time_scale = 8.0
[supervisor]
stages = ["sim", "capture", "hwio", "probe", "operator"]
heartbeat_deadline_ms = 10000
startup_timeout_ms = 90000
`;
  const capture = `
[camera]
backend = "synthetic"
width = 640
height = 360
fps = 15
[supervisor]
stages = ["capture", "probe", "operator"]
heartbeat_deadline_ms = 3000
`;
  writeFileSync(config, common + (graph === "sim" ? sim : capture));
}
const step = (m) => console.log(`[browser-test] ${m}`);
const fail = (m) => { throw new Error(m); };

const run = spawn(pepper, ["run", "--config", config], { stdio: ["ignore", "pipe", "pipe"] });
const lines = [];
const waiters = [];
for (const stream of [run.stdout, run.stderr]) {
  createInterface({ input: stream }).on("line", (l) => {
    lines.push(l);
    for (const w of waiters.splice(0)) w(l) || waiters.push(w);
  });
}
const waitLine = (pred, ms, what) => new Promise((resolve, reject) => {
  const hit = lines.find(pred);
  if (hit) return resolve(hit);
  const t = setTimeout(() => reject(new Error(`timed out waiting for ${what}:\n${lines.slice(-20).join("\n")}`)), ms);
  waiters.push((l) => { if (pred(l)) { clearTimeout(t); resolve(l); return true; } return false; });
});

let browser;
let code = 0;
try {
  const line = await waitLine((l) => l.includes("operator page on http://"), 90_000, "the page address");
  const url = line.match(/http:\/\/[0-9.:]+\//)[0];
  await waitLine((l) => l.includes("stages healthy"), 90_000, "healthy stages");
  step(`page at ${url}`);
  // A fresh profile per run (launchPersistentContext owns --user-data-dir).
  browser = await chromium.launchPersistentContext(join(work, "profile"), {
    executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
    headless: true,
    viewport: { width: 1280, height: 1000 },
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync"],
  });
  const page = browser.pages()[0] ?? await browser.newPage();
  page.on("console", (m) => { if (m.type() === "error") console.log(`[page] ${m.text()}`); });
  await page.goto(url);

  // The live image updates: its src changes and it keeps loading new frames.
  await page.waitForFunction(() => Number(document.getElementById("color").dataset.frames || 0) >= 1, null, { timeout: 90_000 });
  const first = await page.$eval("#color", (e) => ({ src: e.src, n: Number(e.dataset.frames) }));
  await page.waitForFunction((n) => Number(document.getElementById("color").dataset.frames) >= n + 2, first.n, { timeout: 90_000 });
  const later = await page.$eval("#color", (e) => ({ src: e.src, n: Number(e.dataset.frames), w: e.naturalWidth }));
  if (later.src === first.src || later.w < 64) fail(`live image did not update: ${JSON.stringify([first, later])}`);
  step(`live image updated (${later.n} images loaded, ${later.w} px wide)`);
  await page.waitForFunction(() => document.getElementById("health").textContent === "all healthy", null, { timeout: 30_000 });
  await page.waitForFunction(() => document.querySelectorAll("#stages tr").length >= 3, null, { timeout: 30_000 });

  // Depth: the colour scale in mm is in the state and drawn under the image (taller than the
  // color image by the bar); the caption names it.
  await page.waitForFunction(() => /turbo scale \d+-\d+ mm/.test(document.getElementById("depth-info").textContent), null, { timeout: 30_000 });
  const sizes = await page.evaluate(() => [document.getElementById("color").naturalHeight, document.getElementById("depth").naturalHeight]);
  if (!(sizes[1] > sizes[0])) fail(`the depth image has no scale bar under it: heights ${sizes}`);
  step(`depth ${await page.textContent("#depth-info")}`);
  // Sparklines: every stage row gets a rate and a p99 line once two history samples exist.
  await page.waitForFunction(() => {
    const rows = [...document.querySelectorAll("#stages tr")].slice(1);
    return rows.length >= 2 && rows.every((r) => r.querySelectorAll("svg.spark polyline").length === 2);
  }, null, { timeout: 60_000 });
  step(`sparklines in ${await page.evaluate(() => document.querySelectorAll("#stages svg.spark polyline").length)} cells`);
  // The harvest log's counts per outcome.
  const outcomes = await page.$$eval("#outcomes .bar .label", (ls) => ls.map((l) => l.textContent));
  for (const o of ["success", "failed", "aborted", "refused"]) if (!outcomes.includes(o)) fail(`no ${o} count: ${outcomes}`);
  // At 1280 px nothing overflows: no horizontal scroll, no panel wider than its box.
  const overflow = await page.evaluate(() => {
    const bad = [...document.querySelectorAll("section")].filter((s) => s.scrollWidth > s.clientWidth + 1).map((s) => s.querySelector("h2").textContent);
    return { page: document.documentElement.scrollWidth, bad };
  });
  if (overflow.page > 1280 || overflow.bad.length) fail(`panels overflow at 1280 px: ${JSON.stringify(overflow)}`);
  step("all panels fit at 1280 px");

  // Without the token, stop is refused.
  await page.fill("#token", "");
  await page.click("#btn-stop");
  await page.waitForFunction(() => /^stop: 40[13]/.test(document.getElementById("action-result").textContent), null, { timeout: 30_000 });
  step(`without token: ${await page.textContent("#action-result")}`);

  // With the token, stop is accepted: the operator holds the safe state.
  await page.fill("#token", TOKEN);
  await page.click("#btn-stop");
  await page.waitForFunction(() => /^stop: 200/.test(document.getElementById("action-result").textContent), null, { timeout: 30_000 });
  await page.waitForFunction(() => document.getElementById("mode").textContent === "stopped", null, { timeout: 30_000 });
  await waitLine((l) => l.includes("operator: SafeStop"), 30_000, "the SafeStop command");
  step(`with token: ${await page.textContent("#action-result")}; mode stopped, SafeStop published`);
  if (lines.some((l) => l.includes("[hwio]"))) {
    // hwio got the command and the emulated controller and end-effector acknowledged the stop.
    await waitLine((l) => l.includes("[hwio]") && l.includes("safety stop (command"), 30_000, "hwio's safety stop");
    await waitLine((l) => l.includes("[hwio]") && l.includes("safe state: arm stopped"), 30_000, "the emulated arm stopped");
    await page.waitForFunction(() => document.getElementById("phase").textContent === "safe stop", null, { timeout: 30_000 });
    step("hwio stopped the emulated arm; the page shows the phase 'safe stop'");
  }
  await page.screenshot({ path: join(outDir, "operator-page.png"), fullPage: true });
  step(`screenshot ${join(outDir, "operator-page.png")}`);

  await page.click("#btn-start");
  await page.waitForFunction(() => document.getElementById("mode").textContent === "running", null, { timeout: 30_000 });
  step("start accepted: running again");
  if (lines.some((l) => l.includes("[hwio]"))) {
    await waitLine((l) => l.includes("[hwio]") && l.includes("back at the initial pose"), 90_000, "hwio's resume");
    step("hwio resumed");
  }
  step("PASS");
} catch (e) {
  console.error(`[browser-test] FAIL: ${e.message}`);
  code = 1;
} finally {
  if (browser) await browser.close().catch(() => {});
  run.kill("SIGTERM");
  await new Promise((r) => { run.once("exit", r); setTimeout(r, 15_000); });
  rmSync(work, { recursive: true, force: true });
}
process.exit(code);
