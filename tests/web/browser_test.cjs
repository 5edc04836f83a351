// The web view in a real browser: Debian's chromium, headless, driven by
// playwright-core (npm; deploy/install-deps.sh installs both). A real
// ccbetad serves the page while the simulated hexapod learns through it;
// the test checks that the heatmap's pixels change as entries change, that
// hovering a cell shows that entry as the API reports it, and that clicking
// follows it. It saves a screenshot (--screenshot).
//
// With --tokens, the page asks for a token and works once given a read one.
//
//   node browser_test.cjs --ccbetad=PATH --ccbeta=PATH --hexapod=PATH --dir=TMP
//                         [--screenshot=PNG] [--chromium=PATH]
"use strict";

const {chromium} = require("playwright-core");
const {spawn, spawnSync} = require("child_process");
const fs = require("fs");
const http = require("http");
const path = require("path");

const args = Object.fromEntries(process.argv.slice(2).map((a) => {
  const [k, ...v] = a.replace(/^--/, "").split("=");
  return [k, v.join("=")];
}));
const dir = args.dir;
fs.rmSync(dir, {recursive: true, force: true});
fs.mkdirSync(dir, {recursive: true});

const children = [];
let failed = false;
function check(ok, what) {
  console.log((ok ? "ok   " : "FAIL ") + what);
  if (!ok) failed = true;
}
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function getJson(port, p) {
  return new Promise((resolve, reject) => {
    http.get({host: "127.0.0.1", port, path: p}, (res) => {
      let body = "";
      res.on("data", (c) => (body += c));
      res.on("end", () => resolve({status: res.statusCode, body: JSON.parse(body)}));
    }).on("error", reject);
  });
}

// Starts ccbetad (on unix:DIR/NAME.sock, database DIR/NAME.db) and resolves
// with the process and the web view's port.
function startServer(name = "ccbeta", extra = []) {
  const p = spawn(args.ccbetad, [
    `--listen=unix:${dir}/${name}.sock`, `--db=${dir}/${name}.db`, "--http_listen=127.0.0.1:0",
    ...extra,
  ], {stdio: ["ignore", "ignore", "pipe"]});
  children.push(p);
  return new Promise((resolve, reject) => {
    let err = "";
    const timer = setTimeout(() => reject(new Error("ccbetad did not start: " + err)), 20000);
    p.stderr.on("data", (c) => {
      err += c;
      const m = err.match(/web view on .* \(port (\d+)\)/);
      if (m) {
        clearTimeout(timer);
        resolve({process: p, port: Number(m[1])});
      }
    });
    p.on("exit", (code) => reject(new Error(`ccbetad exited ${code}: ${err}`)));
  });
}

async function main() {
  const server = await startServer();
  const port = server.port;
  // The hexapod learns with C-Trace through the server: a [1024, 4] table.
  const learner = spawn(args.hexapod, [
    "run", "--server", `unix:${dir}/ccbeta.sock`, "--steps", "10000000", "--runs", "1",
    "--learner", "ctrace-fv", "--out", `${dir}/hexapod`,
  ], {stdio: "ignore"});
  children.push(learner);
  let table = null;
  // Bounded at 60 s: the learner's first batches can take a while on a
  // loaded machine.
  for (let i = 0; i < 600 && !table; ++i) {
    const t = (await getJson(port, "/api/tables")).body;
    if (t.length > 0 && t[0].total_updates > 0) table = t[0];
    else await sleep(100);
  }
  check(table !== null, "the learner's table appears in the API");
  if (!table) return;
  check(JSON.stringify(table.shape) === "[1024,4]", `its shape is [1024, 4] (${table.shape})`);

  // A fresh profile each run (playwright passes it as --user-data-dir).
  const browser = await chromium.launchPersistentContext(`${dir}/profile`, {
    executablePath: args.chromium || "/usr/bin/chromium",
    headless: true,
    viewport: {width: 1400, height: 1000},
    args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync"],
  });
  try {
    const page = await browser.newPage();
    const errors = [];
    page.on("pageerror", (e) => errors.push(e.message));
    page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
    await page.goto(`http://127.0.0.1:${port}/#${encodeURIComponent(table.name)}`);
    await page.waitForSelector("#map-estimate-0", {timeout: 10000});
    const tiles = await page.$$eval(".tiles canvas", (cs) => cs.length);
    check(tiles === 12, `four maps each of estimate, beta and updates (${tiles} canvases)`);
    const size = await page.$eval("#map-estimate-0", (c) => [c.width, c.height]);
    check(size[0] === size[1] && size[0] >= 32, `each map is square, 32 x 32 cells (${size})`);

    // The pixels of the estimate maps, hashed.
    const pixels = () => page.evaluate(() => {
      let h = 0;
      for (const c of document.querySelectorAll("canvas[id^=map-estimate]")) {
        const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
        for (let i = 0; i < d.length; i += 4) h = (h * 31 + d[i] * 7 + d[i + 1] * 3 + d[i + 2]) | 0;
      }
      return h;
    });
    const before = await pixels();
    let changed = false;
    for (let i = 0; i < 120 && !changed; ++i) {
      await sleep(250);
      changed = (await pixels()) !== before;
    }
    check(changed, "the heatmap's pixels change while the learner streams");

    // Stop the learner, let the page catch up, then hover the most-updated
    // entry and compare the tip with the API.
    learner.kill("SIGKILL");
    let last = -1, same = 0;
    for (let i = 0; i < 80 && same < 4; ++i) {
      await sleep(250);
      const v = await page.evaluate(() => document.body.dataset.version);
      same = v === last ? same + 1 : 0;
      last = v;
    }
    const entries = (await getJson(port, `/api/tables/${table.name}/entries`)).body;
    let key = 0;
    entries.updates.forEach((u, k) => { if (u > entries.updates[key]) key = k; });
    // Where the entry is drawn, from the layout the page documents, not from
    // the page's own code: a [1024, 4] table is four 32 x 32 maps, one per
    // action (k % 4), state k / 4 in row-major order.
    const t = key % 4, s = Math.floor(key / 4), r = Math.floor(s / 32), c = s % 32;
    const box = await page.locator(`#map-estimate-${t}`).boundingBox();
    const cell = box.width / 32;
    await page.mouse.move(box.x + (c + 0.5) * cell, box.y + (r + 0.5) * cell);
    await page.waitForSelector("#tip:not([hidden])", {timeout: 5000});
    const tip = await page.textContent("#tip");
    // The tip's numbers: 4 significant digits, exponential (3 digits) below
    // 1e-3 or from 1e5; written here again, so a page that formats wrongly
    // fails.
    const fmt = (v) => {
      const a = Math.abs(v);
      return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(2) : String(Number(v.toPrecision(4)));
    };
    const want = `key ${key} (${s}, ${t})\nestimate ${fmt(entries.estimate[key])}\n` +
                 `beta ${fmt(entries.beta[key])}\nupdates ${entries.updates[key]}`;
    check(tip === want, `hovering entry ${key} shows it as the API does:\n${tip}\n(want)\n${want}`);

    await page.mouse.click(box.x + (c + 0.5) * cell, box.y + (r + 0.5) * cell);
    await page.waitForSelector("#follow:not([hidden])", {timeout: 5000});
    const title = await page.textContent("#follow-title");
    check(title.startsWith(`entry ${key} `), `clicking follows entry ${key} (${title})`);
    await sleep(1200);
    const inked = await page.$eval("#trace", (cv) => {
      const d = cv.getContext("2d").getImageData(0, 0, cv.width, cv.height).data;
      let n = 0;
      for (let i = 3; i < d.length; i += 4) n += d[i] > 0;
      return n;
    });
    check(inked > 200, `its line plot is drawn (${inked} pixels)`);
    check(errors.length === 0, `no script errors (${errors.join("; ")})`);

    if (args.screenshot) {
      await page.screenshot({path: args.screenshot, fullPage: true});
      console.log("wrote " + args.screenshot);
    }

    // Issue 19. A table made after the page loaded appears in its list (it
    // was fetched once).
    const cli = (...argv) => spawnSync(args.ccbeta, [`--server=unix:${dir}/ccbeta.sock`, ...argv],
                                       {encoding: "utf8"});
    const made = cli("create", "cube", "--shape", "3x3x3");
    check(made.status === 0, `a [3, 3, 3] table made after the page loaded (${made.stderr})`);
    cli("observe", "cube", "13", "0.5");
    let listed = false;
    for (let i = 0; i < 100 && !listed; ++i) {
      await sleep(100);
      listed = await page.$$eval("#tables a span", (s) => s.some((e) => e.textContent === "cube"));
    }
    check(listed, "it appears in the list without a reload");
    // Drawn as three 3 x 3 slices (it was one square with a corner
    // missing), counts from 0 (the legend said -0.39 to 0.65), and no
    // stray "; " for a missing description.
    await page.goto(`http://127.0.0.1:${port}/#cube`);
    // Only a hash change: wait for the cube itself, not the maps still shown.
    await page.waitForFunction(
        () => window.ccbetaView.table && window.ccbetaView.table.name === "cube" &&
              document.getElementById("map-estimate-2") !== null, null, {timeout: 10000});
    const cube = await page.evaluate(() => {
      const L = window.ccbetaView.layout;
      return {tiles: L.tiles, rows: L.rows, cols: L.cols, labels: L.labels,
              lo: document.getElementById("lo-updates").textContent,
              meta: document.getElementById("meta").textContent};
    });
    check(cube.tiles === 3 && cube.rows === 3 && cube.cols === 3,
          `three slices of 3 x 3 (${cube.tiles} of ${cube.rows} x ${cube.cols})`);
    check(cube.labels.join("|") === "[0, :, :]|[1, :, :]|[2, :, :]",
          `labelled by the first index (${cube.labels})`);
    check(cube.lo === "0", `the counts' legend starts at 0 (${cube.lo})`);
    check(!/;\s*$/.test(cube.meta), `no stray "; " after a missing description (${cube.meta})`);
    // A table that is not there keeps the page: the list, and why.
    await page.goto(`http://127.0.0.1:${port}/#nope`);
    let nope = null;
    for (let i = 0; i < 100 && !nope; ++i) {
      await sleep(100);
      nope = await page.evaluate(() => {
        const meta = document.getElementById("meta").textContent;
        const links = document.querySelectorAll("#tables a").length;
        return meta.includes("nope") && links > 0 ? {meta, links} : null;
      });
    }
    check(nope !== null, `#nope keeps the list and says why (${nope && nope.meta})`);
    // Nor does a hash that is not valid percent-encoding end the page's
    // script (decodeURIComponent threw, outside any catch).
    await page.goto(`http://127.0.0.1:${port}/#%ff%fe`);
    let bad = null;
    for (let i = 0; i < 100 && !bad; ++i) {
      await sleep(100);
      bad = await page.evaluate(() => {
        const meta = document.getElementById("meta").textContent;
        // Not the #nope message still shown: the server's answer for this name.
        return meta.includes("no table has that name") &&
            document.querySelectorAll("#tables a").length > 0 ? meta : null;
      });
    }
    check(bad !== null, `#%ff%fe keeps the list and says why (${bad})`);
  } finally {
    await browser.close();
  }
  server.process.kill("SIGTERM");
  const code = await new Promise((r) => server.process.on("exit", r));
  check(code === 0, `ccbetad stopped cleanly (exit ${code})`);
  await withTokens();
}

// With --tokens the page asks for a token, and shows the tables once given
// a read token.
async function withTokens() {
  fs.writeFileSync(`${dir}/tokens`, "reader-token-0123456789 read\nadmin-token-0123456789 admin\n",
                   {mode: 0o600});
  fs.writeFileSync(`${dir}/admin-token`, "admin-token-0123456789\n", {mode: 0o600});
  const server = await startServer("guarded", [`--tokens=${dir}/tokens`]);
  const made = spawnSync(args.ccbeta, [`--server=unix:${dir}/guarded.sock`,
                                       `--token_file=${dir}/admin-token`, "create", "secret",
                                       "--shape", "8x2"]);
  check(made.status === 0, `a table made with the admin token (${made.stderr})`);
  const browser = await chromium.launchPersistentContext(`${dir}/profile2`, {
    executablePath: args.chromium || "/usr/bin/chromium",
    headless: true,
    args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync"],
  });
  try {
    const page = await browser.newPage();
    await page.goto(`http://127.0.0.1:${server.port}/`);
    await page.waitForSelector("#token-form:not([hidden])", {timeout: 10000});
    const listed = await page.$$eval("nav a", (as) => as.length);
    check(listed === 0, "without a token the page asks for one and shows no table");
    await page.fill("#token", "reader-token-0123456789");
    await page.click("#token-form button");
    await page.waitForSelector("nav a", {timeout: 10000});
    const names = await page.$$eval("nav a span", (ss) => ss.map((x) => x.textContent));
    check(names.join() === "secret", `with the read token it lists the table (${names})`);
    await page.click("nav a");
    await page.waitForSelector("#map-estimate-0", {timeout: 10000});
    const tiles = await page.$$eval(".tiles canvas", (cs) => cs.length);
    check(tiles === 6, `and draws its two maps of each kind (${tiles} canvases)`);
  } finally {
    await browser.close();
  }
  server.process.kill("SIGTERM");
  const code = await new Promise((r) => server.process.on("exit", r));
  check(code === 0, `the guarded ccbetad stopped cleanly (exit ${code})`);
}

main()
  .catch((e) => { console.log("FAIL " + e.stack); failed = true; })
  .finally(() => {
    for (const p of children) if (p.exitCode === null) p.kill("SIGKILL");
    process.exit(failed ? 1 : 0);
  });
