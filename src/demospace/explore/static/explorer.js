// demospace latent explorer: sliders and a gamepad choose a latent; the server decodes it.
// Everything is served by the local server (no CDN). window.demospace exposes the state for tests.
"use strict";

const DEAD_ZONE = 0.15;        // stick deflection ignored around the centre
const RATE = 0.6;              // box half-widths per second at full deflection
const STICK_AXES = 4;          // left x, left y, right x, right y
const BUTTONS = { snap: 0, export: 1, nextDemo: 2, prevPage: 4, nextPage: 5 };

const state = {
  info: null, z: [], last: null, seq: 0, shown: 0, inFlight: false, pending: false,
  page: 0, prevButtons: {}, lastFrame: null, demoCursor: -1, ready: false, decodes: 0,
  latencies: [], exports: [], gamepad: null,
};
window.demospace = { state };

function $(id) { return document.getElementById(id); }
function fmt(v) { return Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(3) : v.toFixed(4); }

async function api(path, body) {
  const opts = body === undefined ? {} : {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) };
  const res = await fetch(path, opts);
  const data = await res.json().catch(() => ({ error: `HTTP ${res.status}` }));
  if (!res.ok) { const e = new Error(data.error || `HTTP ${res.status}`); e.status = res.status; throw e; }
  return data;
}

// --- sliders -----------------------------------------------------------------------------
function buildSliders(info) {
  const box = $("sliders");
  box.innerHTML = "";
  for (let j = 0; j < info.latent_dim; j++) {
    const lo = info.box.lower[j], hi = info.box.upper[j];
    const row = document.createElement("div");
    row.className = "slider";
    row.id = `slider-row-${j}`;
    const label = document.createElement("label");
    label.textContent = `z${j + 1}`;
    label.htmlFor = `z${j}`;
    const input = document.createElement("input");
    Object.assign(input, { type: "range", id: `z${j}`, min: lo, max: hi, step: (hi - lo) / 1000 || 1e-6 });
    input.value = state.z[j];
    const out = document.createElement("output");
    out.id = `z${j}-value`;
    out.textContent = fmt(state.z[j]);
    input.addEventListener("input", () => { state.z[j] = parseFloat(input.value); out.textContent = fmt(state.z[j]); requestDecode(); });
    row.append(label, input, out);
    box.append(row);
  }
  markDriven();
}

function syncSliders() {
  state.z.forEach((v, j) => { $(`z${j}`).value = v; $(`z${j}-value`).textContent = fmt(v); });
}

function setLatent(z) {
  const { lower, upper } = state.info.box;
  state.z = z.map((v, j) => Math.min(upper[j], Math.max(lower[j], v)));
  syncSliders();
  requestDecode();
}
window.demospace.setLatent = setLatent;

// --- decoding (latest request wins; one in flight) --------------------------------------------
function requestDecode() {
  if (state.inFlight) { state.pending = true; return; }
  state.inFlight = true;
  const seq = ++state.seq, z = state.z.slice(), t0 = performance.now();
  const next = () => {  // send the newest latent while this answer is drawn
    state.inFlight = false;
    if (state.pending) { state.pending = false; requestDecode(); }
  };
  api("/api/decode", { z }).then((res) => {
    const ms = performance.now() - t0;
    state.latencies.push(ms);
    $("latency").textContent = `${ms.toFixed(1)} ms`;
    next();
    if (seq >= state.shown) { state.shown = seq; state.last = res; render(res); state.decodes++; }
  }).catch((e) => {
    next();
    $("box-status").textContent = `decode failed: ${e.message}`; $("box-status").className = "bad";
  });
}
window.demospace.decodeNow = requestDecode;
window.demospace.render = (res) => render(res);  // for the latency benchmark

// --- plotting ------------------------------------------------------------------------------
function column(traj, j) { return traj.map((r) => r[j]); }
function every(v, k = 4) { return v.filter((_, i) => i % k === 0 || i === v.length - 1); }

function quatRotate(q, v) {  // q = (w, x, y, z), normalised here
  const n = Math.hypot(q[0], q[1], q[2], q[3]) || 1;
  const w = q[0] / n, x = q[1] / n, y = q[2] / n, z = q[3] / n;
  const tx = 2 * (y * v[2] - z * v[1]), ty = 2 * (z * v[0] - x * v[2]), tz = 2 * (x * v[1] - y * v[0]);
  return [v[0] + w * tx + (y * tz - z * ty), v[1] + w * ty + (z * tx - x * tz), v[2] + w * tz + (x * ty - y * tx)];
}

function glyphs(traj, pi, qi, steps, len, width, suffix) {
  const axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]], colours = ["#e53935", "#43a047", "#1e88e5"];
  return axes.map((a, k) => {
    const xs = [], ys = [], zs = [];
    for (const i of steps) {
      const p = pi.map((j) => traj[i][j]), q = qi.map((j) => traj[i][j]), d = quatRotate(q, a);
      xs.push(p[0], p[0] + len * d[0], null); ys.push(p[1], p[1] + len * d[1], null); zs.push(p[2], p[2] + len * d[2], null);
    }
    return { type: "scatter3d", mode: "lines", x: xs, y: ys, z: zs, line: { color: colours[k], width },
             name: `tool ${"xyz"[k]}${suffix}`, showlegend: suffix === " (start)", hoverinfo: "skip" };
  });
}

function colourTimes(res) {
  if (res.timing) return { values: res.timing.real_time, title: state.info.duration ? "time (s), demo timing" : "time, demo timing" };
  const d = state.info.duration;
  return { values: d ? res.times.map((t) => t * d) : res.times, title: d ? "time (s)" : "time" };
}

function render(res) {
  const info = state.info, traj = res.trajectory, pi = info.position_index, qi = info.quaternion_index;
  const ct = colourTimes(res);
  const marker = { color: ct.values, colorscale: "Viridis", size: 4, showscale: true, colorbar: { title: { text: ct.title }, len: 0.6 } };
  const near = res.nearest ? res.nearest.trajectory : null;
  let traces, layout;
  if (info.kind === "path2d") {
    const [a, b] = pi.length >= 2 ? pi : [0, 1];
    traces = [
      { type: "scatter", mode: "lines", x: column(traj, a), y: column(traj, b), line: { color: "#90a4ae", width: 2 }, name: "generated" },
      { type: "scatter", mode: "markers", x: every(column(traj, a)), y: every(column(traj, b)), marker: { ...marker, color: every(marker.color), size: 6 }, name: "time", hoverinfo: "skip" },
      { type: "scatter", mode: "markers", x: [traj[0][a]], y: [traj[0][b]], marker: { size: 15, color: "#d32f2f", symbol: "circle-open", line: { width: 3 } }, name: "start" },
    ];
    if (near) traces.push({ type: "scatter", mode: "lines", x: column(near, a), y: column(near, b), line: { color: "#9e9e9e", dash: "dash" }, name: `nearest demo (${res.nearest.label})` });
    layout = { xaxis: { title: { text: info.channels[a] } }, yaxis: { title: { text: info.channels[b] }, scaleanchor: "x" } };
  } else if (info.kind === "pose3d" || info.kind === "path3d") {
    const [a, b, c] = pi;
    traces = [
      { type: "scatter3d", mode: "lines", x: column(traj, a), y: column(traj, b), z: column(traj, c), line: { color: "#90a4ae", width: 4 }, name: "generated" },
      { type: "scatter3d", mode: "markers", x: every(column(traj, a)), y: every(column(traj, b)), z: every(column(traj, c)), marker: { ...marker, color: every(marker.color), size: 3 }, name: "time", hoverinfo: "skip" },
      { type: "scatter3d", mode: "markers", x: [traj[0][a]], y: [traj[0][b]], z: [traj[0][c]], marker: { size: 8, color: "#d32f2f" }, name: "start" },
    ];
    if (near) traces.push({ type: "scatter3d", mode: "lines", x: column(near, a), y: column(near, b), z: column(near, c), line: { color: "#9e9e9e", width: 2, dash: "dash" }, name: `nearest demo (${res.nearest.label})` });
    if (info.kind === "pose3d" && qi.length === 4) {
      const extent = (t) => Math.max(...[a, b, c].map((j) => { const v = column(t, j); return Math.max(...v) - Math.min(...v); }));
      const ext = Math.max(extent(traj), near ? extent(near) : 0, 1e-3);
      const n = traj.length, steps = [1, 2, 3, 4, 5].map((k) => Math.round((k * (n - 1)) / 5));
      traces.push(...glyphs(traj, pi, qi, steps, 0.12 * ext, 3, ""), ...glyphs(traj, pi, qi, [0], 0.25 * ext, 8, " (start)"));
    }
    layout = { scene: { aspectmode: "data", xaxis: { title: { text: info.channels[a] } }, yaxis: { title: { text: info.channels[b] } }, zaxis: { title: { text: info.channels[c] } } } };
  } else {
    traces = info.channels.map((ch, j) => ({ type: "scatter", mode: "lines", x: res.times, y: column(traj, j), name: ch }));
    layout = { xaxis: { title: { text: "time" } } };
  }
  Object.assign(layout, { margin: { l: 50, r: 10, t: 30, b: 40 }, legend: { orientation: "h" }, uirevision: "keep",
                          title: { text: `z = [${res.z.map(fmt).join(", ")}]`, font: { size: 12 } } });
  const drawn = Plotly.react("plot", traces, layout, { responsive: true, displaylogo: false });
  scheduleSpeed(res);
  renderStatus(res);
  return drawn;
}

let speedTimer = null, speedLast = 0, speedRes = null;
function scheduleSpeed(res) {  // the speed plot is secondary: redraw it at most every 150 ms while dragging
  speedRes = res;
  if (speedTimer !== null) return;
  const wait = Math.max(0, 150 - (performance.now() - speedLast));
  speedTimer = setTimeout(() => { speedTimer = null; speedLast = performance.now(); renderSpeed(speedRes); }, wait);
}

function renderSpeed(res) {
  if (!res.speed) { $("speed").style.display = "none"; return; }
  const d = state.info.duration || 1, mid = res.times.slice(1).map((t, i) => ((t + res.times[i]) / 2) * d);
  const traces = [{ type: "scatter", mode: "lines", x: mid, y: res.speed, name: "uniform (canonical) timing" }];
  if (res.timing) {
    const rt = res.timing.real_time, tm = rt.slice(1).map((t, i) => (t + rt[i]) / 2);
    traces.push({ type: "scatter", mode: "lines", x: tm, y: res.timing.speed, name: "nearest demo's timing" });
  }
  const lim = state.info.limits;
  const shapes = lim && lim.max_speed ? [{ type: "line", xref: "paper", x0: 0, x1: 1, y0: lim.max_speed, y1: lim.max_speed, line: { color: "#c62828", dash: "dot" } }] : [];
  Plotly.react("speed", traces, {
    margin: { l: 50, r: 10, t: 10, b: 35 }, shapes, legend: { orientation: "h" }, uirevision: "keep",
    xaxis: { title: { text: state.info.duration ? "time (s)" : "time" } }, yaxis: { title: { text: `speed (${res.speed_unit})` } },
  }, { responsive: true, displaylogo: false });
}

function renderStatus(res) {
  const box = $("box-status");
  box.textContent = res.inside_box ? "inside" : `outside: ${res.box_violations.join("; ")}`;
  box.className = res.inside_box ? "" : "bad";
  if (res.note) { box.textContent += ` (${res.note})`; box.className = "bad"; }
  const s = $("safety-status");
  if (!res.safety.checked) { s.textContent = "no limits (not validated)"; s.className = ""; }
  else { s.textContent = res.safety.ok ? "meets all limits" : res.safety.reasons.join("; "); s.className = res.safety.ok ? "" : "bad"; }
  $("nearest-status").textContent = res.nearest ? `${res.nearest.label} (latent distance ${fmt(res.nearest.distance)})` : "–";
}

// --- demonstrations and export ------------------------------------------------------------------
function snapTo(i) {
  const lat = state.info.demos.latents;
  if (!lat.length) return;
  state.demoCursor = ((i % lat.length) + lat.length) % lat.length;
  $("demo-select").value = String(state.demoCursor);
  setLatent(lat[state.demoCursor].slice());
}

function snapNearest() {
  if (state.last && state.last.nearest) snapTo(state.last.nearest.index);
}

function download(name, text, type) {
  const url = URL.createObjectURL(new Blob([text], { type }));
  const a = document.createElement("a");
  a.href = url; a.download = name; document.body.append(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 5000);
}

async function exportNow() {
  const st = $("export-status");
  st.textContent = "exporting…"; st.className = "status";
  try {
    const res = await api("/api/export", { z: state.z.slice(), formats: ["csv", "json"] });
    state.exports.push(res);
    const files = Object.values(res.files);
    st.textContent = `exported${res.validated ? "" : " (model not validated)"}: ${files.join(", ")}`;
    st.className = "status ok";
    if (res.note) st.textContent += ` (${res.note})`;
    const base = (p) => p.split(/[\\/]/).pop();
    if (res.csv) download(base(res.files.csv), res.csv, "text/csv");
    if (res.json) download(base(res.files.json), JSON.stringify(res.json, null, 1), "application/json");
  } catch (e) {
    state.exports.push({ error: e.message, status: e.status });
    st.textContent = `refused: ${e.message}`; st.className = "status refused";
  }
}

// --- gamepad ---------------------------------------------------------------------------------
function markDriven() {
  const d = state.info ? state.info.latent_dim : 0;
  for (let j = 0; j < d; j++) {
    const k = j - state.page * STICK_AXES;
    $(`slider-row-${j}`).classList.toggle("driven", k >= 0 && k < STICK_AXES);
  }
}

function pads() {
  try { return Array.from((navigator.getGamepads && navigator.getGamepads()) || []).filter((p) => p && p.connected !== false); }
  catch (e) { return []; }
}

function pollGamepad(ts) {
  const dt = state.lastFrame === null ? 0 : Math.min(0.1, (ts - state.lastFrame) / 1000);
  state.lastFrame = ts;
  const list = pads();
  const info = state.info;
  if (list.length && info) {
    const pad = list[0];
    state.gamepad = pad.id;
    const d = info.latent_dim, pages = Math.max(1, Math.ceil(d / STICK_AXES));
    let moved = false;
    for (let k = 0; k < STICK_AXES; k++) {
      const j = state.page * STICK_AXES + k;
      if (j >= d || k >= pad.axes.length) continue;
      let v = pad.axes[k];
      if (!Number.isFinite(v) || Math.abs(v) < DEAD_ZONE) continue;
      v = Math.sign(v) * (Math.abs(v) - DEAD_ZONE) / (1 - DEAD_ZONE);
      if (k % 2 === 1) v = -v;  // stick up is negative on gamepads: up increases the latent
      const half = (info.box.upper[j] - info.box.lower[j]) / 2;
      const next = Math.min(info.box.upper[j], Math.max(info.box.lower[j], state.z[j] + v * RATE * half * dt));
      if (next !== state.z[j]) { state.z[j] = next; moved = true; }
    }
    const pressed = (i) => Boolean(pad.buttons[i] && (pad.buttons[i].pressed || pad.buttons[i].value > 0.5));
    const edge = (i) => { const p = pressed(i), was = state.prevButtons[i]; state.prevButtons[i] = p; return p && !was; };
    if (edge(BUTTONS.snap)) snapNearest();
    if (edge(BUTTONS.nextDemo)) snapTo(state.demoCursor + 1);
    if (edge(BUTTONS.export)) exportNow();
    if (edge(BUTTONS.prevPage)) { state.page = (state.page - 1 + pages) % pages; markDriven(); }
    if (edge(BUTTONS.nextPage)) { state.page = (state.page + 1) % pages; markDriven(); }
    const first = state.page * STICK_AXES + 1, lastDim = Math.min(d, first + STICK_AXES - 1);
    $("gamepad-status").textContent = `${pad.id.slice(0, 40)}: sticks drive z${first}–z${lastDim}`;
    if (moved) { syncSliders(); requestDecode(); }
  }
  requestAnimationFrame(pollGamepad);
}

// --- start -------------------------------------------------------------------------------------
async function start() {
  try {
    const info = await api("/api/info");
    state.info = info;
    state.z = info.centre.slice();
    $("model").textContent = `${info.model_id} · ${info.family} · ${info.latent_dim} latents · ${info.channels.join(", ")}` + (info.task ? ` · ${info.task}` : "");
    const badge = $("badge");
    badge.textContent = info.validated ? "validated box" : "not validated";
    badge.className = info.validated ? "badge validated" : "badge";
    badge.title = info.box_note;
    buildSliders(info);
    const sel = $("demo-select");
    info.demos.labels.forEach((l, i) => { const o = document.createElement("option"); o.value = String(i); o.textContent = l; sel.append(o); });
    $("demo-note").textContent = info.demos.note;
    $("snap").disabled = sel.disabled = !info.demos.labels.length;
    $("snap").addEventListener("click", () => snapTo(parseInt(sel.value || "0", 10)));
    $("centre").addEventListener("click", () => setLatent(info.centre.slice()));
    $("export").addEventListener("click", exportNow);
    window.addEventListener("gamepadconnected", (e) => { $("gamepad-status").textContent = `${e.gamepad.id} connected`; });
    requestDecode();
    requestAnimationFrame(pollGamepad);
    state.ready = true;
  } catch (e) {
    $("model").textContent = `cannot load the model: ${e.message}`;
  }
}

start();
