// The operator pages' one script (no build step, no library): bird's-eye views on a plain canvas.
// /ui: one card per robot stream, fed by server-sent events from /ui/events (service/http/routes_ui.py).
// /ui/upload: POST one .bin scan to /v1/models/<model>/predict and draw the answer.
// Colours as the paper's Figure 1 and terrain/train/figures.py: input blue, prediction green.
"use strict";

const INPUT_COLOR = "#1f4fd8";
const PREDICTION_COLOR = "#2ecc40";
// The page repaints at most this often (10 Hz, the lidar's rate): each repaint draws every robot's newest
// frame, so N robots cost one repaint, not N, and a frame waits at most this long to be shown.
const RENDER_INTERVAL_MS = 100;
const KEY_STORE = "terrain_api_key"; // sessionStorage: the key is gone when the tab closes

function storedKey() {
  return sessionStorage.getItem(KEY_STORE) || "";
}

function bindKeyField(onChange) {
  const field = document.getElementById("key");
  field.value = storedKey();
  const save = () => {
    if (field.value) sessionStorage.setItem(KEY_STORE, field.value);
    else sessionStorage.removeItem(KEY_STORE);
    if (onChange) onChange();
  };
  const form = document.getElementById("keyform");
  if (form) form.addEventListener("submit", (e) => { e.preventDefault(); save(); });
  else field.addEventListener("change", save);
}

// Draw points (flat x, y pairs times `scale` metres) in bird's-eye view: x forward is up, y left is left.
// Pixels are written into one ImageData and put once: thousands of fillRect calls per frame would cost
// the browser (and, on a shared machine, the service) far more CPU. The ImageData and the empty view
// (white, a 10 m grid) are made once per canvas and view, then copied: no allocation per frame.
function bevBuffer(canvas, viewX, viewY) {
  const key = viewX.join() + "/" + viewY.join() + "/" + canvas.width + "x" + canvas.height;
  if (canvas._bev && canvas._bev.key === key) return canvas._bev;
  const w = canvas.width, h = canvas.height;
  const sx = w / (viewY[1] - viewY[0]), sy = h / (viewX[1] - viewX[0]);
  const img = canvas.getContext("2d").createImageData(w, h);
  const empty = new Uint32Array(w * h); // little-endian RGBA: 0xAABBGGRR
  empty.fill(0xffffffff);
  const GRID = 0xffe4e4e4;
  for (let x = Math.ceil(viewX[0] / 10) * 10; x <= viewX[1]; x += 10) {
    const row = Math.min(h - 1, Math.round((viewX[1] - x) * sy));
    empty.fill(GRID, row * w, row * w + w);
  }
  for (let y = Math.ceil(viewY[0] / 10) * 10; y <= viewY[1]; y += 10) {
    const col = Math.min(w - 1, Math.round((viewY[1] - y) * sx));
    for (let row = 0; row < h; row++) empty[row * w + col] = GRID;
  }
  canvas._bev = { key, img, px: new Uint32Array(img.data.buffer), empty, sx, sy };
  return canvas._bev;
}

function drawBev(canvas, viewX, viewY, layers) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height;
  const { img, px, empty, sx, sy } = bevBuffer(canvas, viewX, viewY);
  px.set(empty);
  for (const layer of layers) {
    const c = parseInt(layer.color.slice(1), 16);
    const abgr = (0xff000000 | ((c & 0xff) << 16) | (c & 0xff00) | (c >> 16)) >>> 0;
    const p = layer.points, s = layer.scale, r = layer.size, half = r >> 1;
    for (let i = 0; i + 1 < p.length; i += 2) {
      const cx = Math.round((viewY[1] - p[i + 1] * s) * sx) - half, cy = Math.round((viewX[1] - p[i] * s) * sy) - half;
      for (let dy = 0; dy < r; dy++) {
        const yy = cy + dy;
        if (yy < 0 || yy >= h) continue;
        for (let dx = 0; dx < r; dx++) {
          const xx = cx + dx;
          if (xx >= 0 && xx < w) px[yy * w + xx] = abgr;
        }
      }
    }
  }
  ctx.putImageData(img, 0, 0);
  const ox = viewY[1] * sx, oy = viewX[1] * sy; // the robot, pointing forward
  ctx.fillStyle = "#000000";
  ctx.beginPath();
  ctx.moveTo(ox, oy - 7); ctx.lineTo(ox - 4, oy + 4); ctx.lineTo(ox + 4, oy + 4);
  ctx.fill();
}

function int16s(b64) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Int16Array(bytes.buffer);
}

function ms(v) {
  return v === undefined ? "–" : v.toFixed(1) + " ms";
}

// ---------------------------------------------------------------- /ui

function operatorPage() {
  const robots = new Map(); // source -> {card, latest frame, frames seen}
  const status = document.getElementById("status");
  let source = null;
  let dirty = false;
  let lastRender = -Infinity; // performance.now() of the last repaint

  function setStatus(text, bad) {
    status.textContent = text;
    status.className = bad ? "bad" : "";
  }

  function card(name) {
    let r = robots.get(name);
    if (r) return r;
    const el = document.createElement("section");
    el.className = "robot";
    el.dataset.source = name;
    el.dataset.frames = "0";
    el.innerHTML = '<h2></h2><canvas width="320" height="400"></canvas><dl>' +
      "<dt>model</dt><dd data-f=model></dd><dt>rate</dt><dd data-f=rate></dd>" +
      "<dt>queue</dt><dd data-f=queue></dd><dt>preprocess</dt><dd data-f=preprocess></dd>" +
      "<dt>inference</dt><dd data-f=inference></dd><dt>baseline</dt><dd data-f=baseline></dd>" +
      "<dt>total</dt><dd data-f=total></dd>" +
      "<dt>frames</dt><dd data-f=frames></dd><dt>age</dt><dd data-f=age></dd>" +
      "<dt>points</dt><dd data-f=points></dd></dl>";
    el.querySelector("h2").textContent = name;
    const main = document.getElementById("robots"); // cards in name order, wherever a robot joins
    const after = [...main.children].find((c) => c.dataset.source > name);
    main.insertBefore(el, after || null);
    document.getElementById("empty").hidden = true;
    r = { el, fields: {}, frame: null, frames: 0, drawn: -1 };
    robots.set(name, r);
    return r;
  }

  function render() { // at most once per RENDER_INTERVAL_MS: only each robot's newest frame is drawn
    dirty = false;
    lastRender = performance.now();
    for (const r of robots.values()) {
      const f = r.frame;
      if (!f || r.drawn === f.seq) continue;
      r.drawn = f.seq;
      drawBev(r.el.querySelector("canvas"), f.view_x_m, f.view_y_m, [
        { points: int16s(f.input_cm), scale: 0.01, color: INPUT_COLOR, size: 2 },
        { points: int16s(f.predicted_cm), scale: 0.01, color: PREDICTION_COLOR, size: 3 },
      ]);
      const set = (k, v) => { // a field that did not change is not written: no layout for it
        const el = r.fields[k] || (r.fields[k] = r.el.querySelector(`[data-f=${k}]`));
        if (el.textContent !== v) el.textContent = v;
      };
      set("model", `${f.model} v${f.version}`);
      set("rate", f.rate_hz.toFixed(1) + " Hz");
      // "baseline": a fused version's geometric baseline, beside the other stages ("–" for the network alone)
      for (const k of ["queue", "preprocess", "inference", "baseline", "total"]) set(k, ms(f.timing_ms[k]));
      set("points", `${f.n_input} in, ${f.n_predicted} predicted`);
      set("age", ((Date.now() / 1000 - f.published_s) * 1000).toFixed(0) + " ms"); // since it was published
      set("frames", String(r.frames));
      r.el.dataset.frames = String(r.frames);
      r.el.dataset.seq = String(f.seq);
    }
  }

  function connect() {
    if (source) source.close();
    const key = storedKey();
    source = new EventSource("/ui/events" + (key ? "?key=" + encodeURIComponent(key) : ""));
    source.onopen = () => setStatus("live", false);
    source.onerror = async () => {
      // EventSource hides the status: ask once, so a wrong key says so instead of retrying forever
      const ctl = new AbortController();
      const probe = await fetch("/ui/events" + (key ? "?key=" + encodeURIComponent(key) : ""),
        { signal: ctl.signal }).catch(() => null);
      ctl.abort(); // only the status was wanted, not the stream
      if (probe && probe.status === 401) {
        source.close();
        setStatus("the service needs its API key: enter it above", true);
      } else {
        setStatus("reconnecting…", true);
      }
    };
    source.addEventListener("frame", (e) => {
      const f = JSON.parse(e.data);
      const r = card(f.source);
      r.frame = f;
      r.frames += 1;
      if (!dirty) { // one repaint for all robots at most every RENDER_INTERVAL_MS: robots at 10 Hz share it
        dirty = true;
        const wait = lastRender + RENDER_INTERVAL_MS - performance.now();
        if (wait > 0) setTimeout(() => requestAnimationFrame(render), wait);
        else requestAnimationFrame(render);
      }
    });
  }

  bindKeyField(connect);
  connect();
}

// ---------------------------------------------------------------- /ui/upload

async function uploadPage() {
  // The listeners are bound before the view settings arrive: a file picked while /ui/view is still
  // loading must not be dropped; predict() waits for the settings itself.
  const viewReady = fetch("/ui/view").then((r) => r.json());
  const canvas = document.getElementById("bev");
  const result = document.getElementById("result");
  const drop = document.getElementById("drop");
  bindKeyField(null);

  async function predict(file) {
    result.className = "";
    result.textContent = `sending ${file.name} (${file.size} bytes)…`;
    const view = await viewReady;
    const body = await file.arrayBuffer();
    const headers = { "Content-Type": "application/octet-stream" };
    if (storedKey()) headers["X-API-Key"] = storedKey();
    const model = encodeURIComponent(document.getElementById("model").value || "pointr-terrain");
    const r = await fetch(`/v1/models/${model}/predict?output=predicted`, { method: "POST", headers, body });
    if (!r.ok) {
      const err = await r.json().catch(() => ({ code: r.status, detail: r.statusText }));
      result.className = "bad";
      result.textContent = `${r.status} ${err.code}: ${err.detail}`;
      return;
    }
    const rows = new Float32Array(await r.arrayBuffer()); // x, y, z, confidence
    const scan = new Float32Array(body.slice(0, body.byteLength - (body.byteLength % 16))); // x, y, z, remission
    const step = Math.max(1, Math.ceil(scan.length / 4 / view.max_input_points));
    const inputXY = [], predXY = [];
    for (let i = 0; i < scan.length; i += 4 * step) inputXY.push(scan[i], scan[i + 1]);
    for (let i = 0; i < rows.length; i += 4) predXY.push(rows[i], rows[i + 1]);
    drawBev(canvas, view.view_x_m, view.view_y_m, [
      { points: inputXY, scale: 1, color: INPUT_COLOR, size: 2 },
      { points: predXY, scale: 1, color: PREDICTION_COLOR, size: 3 },
    ]);
    canvas.dataset.predicted = String(predXY.length / 2);
    result.textContent = `${r.headers.get("X-Model-Name")} v${r.headers.get("X-Model-Version")}: ` +
      `${scan.length / 4} points in, ${rows.length / 4} predicted\n${r.headers.get("Server-Timing")}`;
  }

  const send = (file) => predict(file).catch((err) => { // a network failure: say so, never stay silent
    result.className = "bad";
    result.textContent = `request failed: ${err}`;
  });
  document.getElementById("file").addEventListener("change", (e) => {
    if (e.target.files.length) send(e.target.files[0]);
  });
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    if (e.dataTransfer.files.length) send(e.dataTransfer.files[0]);
  });
  const view = await viewReady;
  drawBev(canvas, view.view_x_m, view.view_y_m, []);
}

if (document.body.dataset.page === "operator") operatorPage();
else if (document.body.dataset.page === "upload") uploadPage();
