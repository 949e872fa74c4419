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

const [pepper, outDir, givenConfig] = process.argv.slice(2);
if (!pepper || !outDir) {
  console.error("usage: node test.mjs PEPPER_BIN OUT_DIR [CONFIG]");
  process.exit(2);
}
mkdirSync(outDir, { recursive: true });
const TOKEN = "browser-test-token-" + process.pid;
const work = mkdtempSync(join(tmpdir(), "pepper-browser-"));
const config = givenConfig ?? join(work, "config.toml");
if (!givenConfig) {
  writeFileSync(config, `
[ipc]
namespace = "browser${process.pid}"
[camera]
backend = "synthetic"
width = 640
height = 360
fps = 15
[supervisor]
stages = ["capture", "probe"]
heartbeat_deadline_ms = 3000
[operator]
address = "127.0.0.1:0"
token = "${TOKEN}"
image_width_px = 640
`);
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
    viewport: { width: 1400, height: 1000 },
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
  await waitLine((l) => l.includes("operator page: SafeStop"), 30_000, "the SafeStop command");
  step(`with token: ${await page.textContent("#action-result")}; mode stopped, SafeStop published`);
  if (lines.some((l) => l.includes("[hwio]"))) {
    await waitLine((l) => l.includes("[hwio]") && l.includes("safety stop"), 30_000, "hwio's safety stop");
    step("hwio obeyed the stop");
  }
  await page.screenshot({ path: join(outDir, "operator-page.png"), fullPage: true });
  step(`screenshot ${join(outDir, "operator-page.png")}`);

  await page.click("#btn-start");
  await page.waitForFunction(() => document.getElementById("mode").textContent === "running", null, { timeout: 30_000 });
  step("start accepted: running again");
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
