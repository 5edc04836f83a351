// The ccbeta web view: the list of tables, and for one table heatmaps of
// its estimates, step sizes and update counts over its shape, refreshed four
// times a second from /api/.../changes. Plain JavaScript on canvas; nothing
// is loaded from anywhere but this server.
"use strict";

const POLL_MS = 250;
const TABLES_MS = 2000;  // the table list follows the server: new tables, counts
const HISTORY = 240;  // samples of a followed entry: a minute at 4 Hz

const view = {
  token: sessionStorage.getItem("ccbeta-token") || "",
  table: null,      // the table's JSON (name, shape, entries, ...)
  layout: null,     // how entries map to tiles, rows and columns
  data: null,       // {estimate, beta, updates}: arrays of the shown entries
  version: 0,       // for /changes
  followed: null,   // a key, or null
  history: [],      // [{estimate, beta}] of the followed key
  timer: null,
};
window.ccbetaView = view;  // for the browser tests

const $ = (id) => document.getElementById(id);

function status(text) { $("status").textContent = text; }

async function api(path) {
  const headers = view.token ? {Authorization: "Bearer " + view.token} : {};
  const response = await fetch(path, {headers, cache: "no-store"});
  if (response.status === 401) {
    $("token-form").hidden = false;
    throw new Error("a read token is needed");
  }
  const body = await response.json();
  if (!response.ok) throw new Error(body.error || response.statusText);
  return body;
}

// ---------------------------------------------------------------------------
// Layout: any shape as tiles of rows x columns.
//   [S, A] with A <= 16: A tiles (one per action), each S states as a square
//                        (a [1024, 4] table is four 32 x 32 maps);
//   [R, C] otherwise:    one tile of R rows and C columns;
//   [..., R, C]:         a tile of R x C per index of the leading dimensions
//                        (a [3, 3, 3] table is three 3 x 3 slices), up to 64;
//   anything else:       the entries in order, as near a square as fits.

function makeLayout(shape, shown) {
  let tiles = 1, rows, cols, labels = [""];
  let keyOf, placeOf;
  if (shape.length === 2 && shape[1] <= 16 && shape[0] * shape[1] === shown) {
    const [states, actions] = shape;
    tiles = actions;
    cols = Math.ceil(Math.sqrt(states));
    rows = Math.ceil(states / cols);
    labels = Array.from({length: actions}, (_, a) => `[:, ${a}]`);
    keyOf = (t, r, c) => { const s = r * cols + c; return s < states ? s * actions + t : -1; };
    placeOf = (k) => { const s = Math.floor(k / actions); return [k % actions, Math.floor(s / cols), s % cols]; };
  } else if (shape.length === 2 && shape[0] * shape[1] === shown) {
    [rows, cols] = shape;
    keyOf = (t, r, c) => r * cols + c;
    placeOf = (k) => [0, Math.floor(k / cols), k % cols];
  } else if (shape.length >= 3 && shape.reduce((a, b) => a * b, 1) === shown &&
             shown / (shape[shape.length - 2] * shape[shape.length - 1]) <= 64) {
    [rows, cols] = shape.slice(-2);
    const lead = shape.slice(0, -2), per = rows * cols;
    tiles = shown / per;
    labels = Array.from({length: tiles}, (_, t) =>
        "[" + multiIndex(t, lead).slice(1, -1) + ", :, :]");
    keyOf = (t, r, c) => t * per + r * cols + c;
    placeOf = (k) => [Math.floor(k / per), Math.floor((k % per) / cols), k % cols];
  } else {
    cols = Math.ceil(Math.sqrt(shown));
    rows = Math.ceil(shown / cols);
    keyOf = (t, r, c) => { const k = r * cols + c; return k < shown ? k : -1; };
    placeOf = (k) => [0, Math.floor(k / cols), k % cols];
  }
  // Cells of at least 2 pixels, tiles of at most about 260 pixels a side.
  const cell = Math.max(2, Math.min(24, Math.floor(260 / Math.max(rows, cols))));
  return {tiles, rows, cols, labels, cell, keyOf, placeOf};
}

// The multi-index of a flat key, e.g. 517 in [1024, 4] is (129, 1).
function multiIndex(key, shape) {
  const out = [];
  for (let d = shape.length - 1; d >= 0; --d) {
    out.unshift(key % shape[d]);
    key = Math.floor(key / shape[d]);
  }
  return "(" + out.join(", ") + ")";
}

// ---------------------------------------------------------------------------
// Colour: a perceptually even ramp (viridis, by its stops), and a grey for
// entries never updated.

const STOPS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
const NEVER = [215, 215, 215];

function ramp(u) {
  u = Math.min(1, Math.max(0, u)) * (STOPS.length - 1);
  const i = Math.min(STOPS.length - 2, Math.floor(u)), f = u - i;
  return STOPS[i].map((v, j) => Math.round(v + f * (STOPS[i + 1][j] - v)));
}

const METRICS = [
  {name: "estimate", title: "estimate Q", scale: (v) => v},
  {name: "beta", title: "step size beta (last update)", scale: (v) => v},
  {name: "updates", title: "updates (log scale)", scale: (v) => Math.log1p(v)},
];

function range(metric) {
  const values = view.data[metric.name], updates = view.data.updates;
  if (metric.name === "updates") {
    // Counts from 0 (a legend of -0.39 to 0.65 once said otherwise).
    let hi = 0;
    for (const v of values) hi = Math.max(hi, metric.scale(v));
    return [0, Math.max(hi, metric.scale(1))];
  }
  let lo = Infinity, hi = -Infinity;
  for (let k = 0; k < values.length; ++k) {
    if (updates[k] === 0 && metric.name !== "updates") continue;
    const v = metric.scale(values[k]);
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  }
  if (!isFinite(lo)) return [0, 1];
  if (hi === lo) return [lo - 0.5, hi + 0.5];
  return [lo, hi];
}

// ---------------------------------------------------------------------------
// Drawing.

function buildMaps() {
  const maps = $("maps");
  maps.textContent = "";
  const L = view.layout;
  for (const metric of METRICS) {
    const panel = document.createElement("div");
    panel.className = "panel";
    const h = document.createElement("h3");
    h.textContent = metric.title;
    panel.appendChild(h);
    const tiles = document.createElement("div");
    tiles.className = "tiles";
    for (let t = 0; t < L.tiles; ++t) {
      const tile = document.createElement("div");
      tile.className = "tile";
      const canvas = document.createElement("canvas");
      canvas.id = `map-${metric.name}-${t}`;
      canvas.width = L.cols * L.cell;
      canvas.height = L.rows * L.cell;
      canvas.dataset.tile = t;
      canvas.addEventListener("mousemove", (e) => hover(e, canvas));
      canvas.addEventListener("mouseleave", () => { $("tip").hidden = true; });
      canvas.addEventListener("click", (e) => follow(keyAt(e, canvas)));
      tile.appendChild(canvas);
      const label = document.createElement("span");
      label.textContent = L.labels[t];
      tile.appendChild(label);
      tiles.appendChild(tile);
    }
    panel.appendChild(tiles);
    const legend = document.createElement("div");
    legend.className = "legend";
    legend.innerHTML = `<span id="lo-${metric.name}"></span>` +
        `<canvas id="legend-${metric.name}" width="200" height="12"></canvas>` +
        `<span id="hi-${metric.name}"></span>` +
        (metric.name === "updates" ? "" : `<span class="hint">grey: never updated</span>`);
    panel.appendChild(legend);
    maps.appendChild(panel);
  }
  for (const metric of METRICS) {
    const c = $(`legend-${metric.name}`).getContext("2d");
    for (let x = 0; x < 200; ++x) {
      const [r, g, b] = ramp(x / 199);
      c.fillStyle = `rgb(${r},${g},${b})`;
      c.fillRect(x, 0, 1, 12);
    }
  }
}

function draw() {
  const L = view.layout, d = view.data;
  for (const metric of METRICS) {
    const [lo, hi] = range(metric);
    const shown = (v) => (metric.name === "updates" ? Math.expm1(v) : v);
    $(`lo-${metric.name}`).textContent = format(shown(lo));
    $(`hi-${metric.name}`).textContent = format(shown(hi));
    for (let t = 0; t < L.tiles; ++t) {
      const canvas = $(`map-${metric.name}-${t}`);
      const ctx = canvas.getContext("2d");
      const image = ctx.createImageData(L.cols, L.rows);
      for (let r = 0; r < L.rows; ++r) {
        for (let c = 0; c < L.cols; ++c) {
          const k = L.keyOf(t, r, c), p = 4 * (r * L.cols + c);
          let rgb = [255, 255, 255];
          if (k >= 0 && k < d.updates.length) {
            rgb = d.updates[k] === 0 && metric.name !== "updates"
                ? NEVER
                : ramp((metric.scale(d[metric.name][k]) - lo) / (hi - lo));
          }
          image.data[p] = rgb[0];
          image.data[p + 1] = rgb[1];
          image.data[p + 2] = rgb[2];
          image.data[p + 3] = 255;
        }
      }
      // Drawn at one pixel a cell, then scaled up without smoothing.
      const small = document.createElement("canvas");
      small.width = L.cols;
      small.height = L.rows;
      small.getContext("2d").putImageData(image, 0, 0);
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(small, 0, 0, canvas.width, canvas.height);
      if (view.followed !== null) {
        const [ft, fr, fc] = L.placeOf(view.followed);
        if (ft === t) {
          ctx.strokeStyle = "#e91e63";
          ctx.lineWidth = 2;
          ctx.strokeRect(fc * L.cell, fr * L.cell, L.cell, L.cell);
        }
      }
    }
  }
  document.body.dataset.version = view.version;  // tests wait on this
}

function format(v) {
  if (!isFinite(v)) return "";
  const a = Math.abs(v);
  return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(2) : String(+v.toPrecision(4));
}

// ---------------------------------------------------------------------------
// Hover and follow.

function keyAt(event, canvas) {
  const L = view.layout, box = canvas.getBoundingClientRect();
  const c = Math.floor((event.clientX - box.left) / (box.width / L.cols));
  const r = Math.floor((event.clientY - box.top) / (box.height / L.rows));
  if (r < 0 || c < 0 || r >= L.rows || c >= L.cols) return -1;
  return L.keyOf(Number(canvas.dataset.tile), r, c);
}

function describe(key) {
  const d = view.data;
  return `key ${key} ${multiIndex(key, view.table.shape)}\n` +
      `estimate ${format(d.estimate[key])}\nbeta ${format(d.beta[key])}\nupdates ${d.updates[key]}`;
}

function hover(event, canvas) {
  const key = keyAt(event, canvas), tip = $("tip");
  if (key < 0 || key >= view.data.updates.length) { tip.hidden = true; return; }
  tip.textContent = describe(key);
  tip.dataset.key = key;
  tip.style.left = event.clientX + 14 + "px";
  tip.style.top = event.clientY + 14 + "px";
  tip.hidden = false;
}

function follow(key) {
  if (key < 0 || key >= view.data.updates.length) return;
  view.followed = key;
  view.history = [];
  $("follow").hidden = false;
  $("follow-title").textContent = `entry ${key} ${multiIndex(key, view.table.shape)}: ` +
      "estimate (blue, left) and beta (orange, right)";
  sample();
  draw();
}

function sample() {
  if (view.followed === null) return;
  const k = view.followed;
  view.history.push({estimate: view.data.estimate[k], beta: view.data.beta[k]});
  if (view.history.length > HISTORY) view.history.shift();
  const canvas = $("trace"), ctx = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
  ctx.clearRect(0, 0, w, h);
  const es = view.history.map((s) => s.estimate);
  let lo = Math.min(...es), hi = Math.max(...es);
  if (hi === lo) { lo -= 0.5; hi += 0.5; }
  const x = (i) => 40 + (i / (HISTORY - 1)) * (w - 80);
  const line = (values, y, colour) => {
    ctx.strokeStyle = colour;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    values.forEach((v, i) => (i ? ctx.lineTo(x(i), y(v)) : ctx.moveTo(x(i), y(v))));
    ctx.stroke();
  };
  line(es, (v) => h - 10 - ((v - lo) / (hi - lo)) * (h - 20), "#1565c0");
  line(view.history.map((s) => s.beta), (v) => h - 10 - v * (h - 20), "#ef6c00");
  ctx.fillStyle = "#333";
  ctx.font = "11px sans-serif";
  ctx.fillText(format(hi), 2, 14);
  ctx.fillText(format(lo), 2, h - 4);
  ctx.fillText("1", w - 30, 14);
  ctx.fillText("0", w - 30, h - 4);
}

// ---------------------------------------------------------------------------
// Loading and polling.

async function showTables() {
  const tables = await api("/api/tables");
  const nav = $("tables");
  nav.textContent = "";
  for (const t of tables) {
    const a = document.createElement("a");
    a.href = "#" + encodeURIComponent(t.name);
    a.className = view.table && view.table.name === t.name ? "current" : "";
    a.innerHTML = `<span></span><small></small>`;
    a.firstChild.textContent = t.name;
    a.lastChild.textContent = `[${t.shape.join(', ')}] ${t.rule}, ${t.total_updates} updates` +
        (t.placement ? `, on ${t.placement.primary_node}` : '');
    nav.appendChild(a);
  }
  if (tables.length === 0) nav.textContent = "no tables yet";
  return tables;
}

// Where the table is served, in a cluster (undefined outside one).
function placementText(placement) {
  if (placement === undefined) return '';
  if (placement === null) return 'a copy this node keeps: the table is placed on no node';
  if (placement.served_here) return `served by this node, ${placement.primary_node}`;
  return `served by node ${placement.primary_node}` +
      (placement.primary_address ? ` at ${placement.primary_address}` : ' (down)') +
      (placement.replica_here ? ': this is this node\'s copy, a replica, which may lag' :
                                ': this is a stale copy this node kept, not updated');
}

async function showTable(name) {
  clearInterval(view.timer);
  const table = await api("/api/tables/" + encodeURIComponent(name));
  const shown = Math.min(table.entries, 262144);
  const entries = await api(`/api/tables/${encodeURIComponent(name)}/entries?from=0&count=${shown}`);
  const changes = await api(`/api/tables/${encodeURIComponent(name)}/changes?since=0`);
  view.table = table;
  view.layout = makeLayout(table.shape, shown);
  view.data = {estimate: entries.estimate, beta: entries.beta, updates: entries.updates};
  view.version = changes.version;
  view.followed = null;
  $("follow").hidden = true;
  $("title").textContent = table.name;
  $('meta').textContent = [
    `shape [${table.shape.join(', ')}], ${table.entries} entries` +
        (shown < table.entries ? ` (the first ${shown} shown)` : ''),
    table.rule_text,
    table.description,
    placementText(table.placement),
  ].filter((part) => part).join('; ');
  $("table").hidden = false;
  buildMaps();
  draw();
  await showTables();
  view.timer = setInterval(poll, POLL_MS);
}

let polling = false;
async function poll() {
  if (polling || !view.table) return;
  polling = true;
  try {
    const name = encodeURIComponent(view.table.name);
    const c = await api(`/api/tables/${name}/changes?since=${view.version}`);
    if (c.too_many) {
      await showTable(view.table.name);
      return;
    }
    const d = view.data;
    for (let i = 0; i < c.keys.length; ++i) {
      const k = c.keys[i];
      if (k >= d.updates.length) continue;
      d.estimate[k] = c.estimate[i];
      d.beta[k] = c.beta[i];
      d.updates[k] = c.updates[i];
    }
    view.version = c.version;
    if (c.keys.length > 0) draw();
    else document.body.dataset.version = view.version;
    sample();
    status(`live: version ${view.version}, ${new Date().toLocaleTimeString()}`);
  } catch (e) {
    status("error: " + e.message);
  } finally {
    polling = false;
  }
}

// The list first, whatever the table: a table that is not there (#nope)
// says so beside it, and the list stays.
async function route() {
  // A hash that is not valid percent-encoding (#%ff) is taken as typed.
  let name = location.hash.slice(1);
  try {
    name = decodeURIComponent(name);
  } catch (e) {
    // URIError: keep it raw; the server says there is no such table.
  }
  try {
    await showTables();
  } catch (e) {
    status("error: " + e.message);
    return;
  }
  try {
    if (name) {
      await showTable(name);
    } else {
      clearInterval(view.timer);
      view.table = null;
      $("table").hidden = true;
    }
    status("live");
  } catch (e) {
    clearInterval(view.timer);
    view.table = null;
    $("maps").textContent = "";
    $("follow").hidden = true;
    $("title").textContent = name;
    $("meta").textContent = e.message;
    $("table").hidden = false;
    status("error: " + e.message);
  }
}

// The list follows the server: tables created or deleted since, and counts.
setInterval(() => { showTables().catch((e) => status("error: " + e.message)); }, TABLES_MS);

$("token-form").addEventListener("submit", (e) => {
  e.preventDefault();
  view.token = $("token").value;
  sessionStorage.setItem("ccbeta-token", view.token);
  $("token-form").hidden = true;
  route();
});
window.addEventListener("hashchange", route);
route();
