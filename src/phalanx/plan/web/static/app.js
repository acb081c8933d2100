// phalanx planner page: plain JavaScript on SVG, no libraries. World coordinates are metres
// (x east, y north); the SVG viewBox is in metres with y flipped so that north is up.
"use strict";

const LAUNCH_LIMIT_M = 40.0;
const SVG_NS = "http://www.w3.org/2000/svg";
const state = {
  scenario: null, comm: 30.0, prediction: null, mode: "drag", draws: 4, seq: 0,
  shown: 0, view: null, editT0: null, lastLatencyMs: null, latencies: [], drag: null,
  predictions: 0, error: null,
};
window.phalanxPlan = state;  // for the browser test and the curious

const $ = (id) => document.getElementById(id);
const svg = $("map");

function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

// --- the drive as a polyline ----------------------------------------------------------
function vertices() {
  const r = state.scenario.rover;
  return [r.start_xy_m, ...r.waypoints_m];
}
function cumulative(v) {
  const c = [0];
  for (let i = 1; i < v.length; i++) c.push(c[i - 1] + Math.hypot(v[i][0] - v[i - 1][0], v[i][1] - v[i - 1][1]));
  return c;
}
function pointAt(s) {
  const v = vertices(), c = cumulative(v);
  s = Math.max(0, Math.min(s, c[c.length - 1]));
  for (let i = 1; i < v.length; i++) {
    if (s <= c[i] + 1e-9 || i === v.length - 1) {
      const len = c[i] - c[i - 1], f = len > 1e-12 ? (s - c[i - 1]) / len : 0;
      return [v[i - 1][0] + f * (v[i][0] - v[i - 1][0]), v[i - 1][1] + f * (v[i][1] - v[i - 1][1])];
    }
  }
  return v[0];
}
function nearestOnPath(p) {  // path length of the closest point of the drive to p
  const v = vertices(), c = cumulative(v);
  let best = { s: 0, d: Math.hypot(p[0] - v[0][0], p[1] - v[0][1]) };
  for (let i = 1; i < v.length; i++) {
    const ax = v[i - 1][0], ay = v[i - 1][1], dx = v[i][0] - ax, dy = v[i][1] - ay;
    const l2 = dx * dx + dy * dy;
    const t = l2 > 0 ? Math.max(0, Math.min(1, ((p[0] - ax) * dx + (p[1] - ay) * dy) / l2)) : 0;
    const d = Math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy);
    if (d < best.d) best = { s: c[i - 1] + t * Math.sqrt(l2), d };
  }
  return best;
}
function pathLength() { const c = cumulative(vertices()); return c[c.length - 1]; }
const launchPose = (node) => pointAt(node.launch_at_distance_m || 0);
const nodeXY = (node) => node.target_xy_m || launchPose(node);  // a drop lands where it is dropped

// --- view --------------------------------------------------------------------------------
function fitView() {
  const pts = [...vertices(), ...state.scenario.nodes.map(nodeXY)];
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of pts) { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); }
  const m = 20;
  state.view = { x0: x0 - m, y0: y0 - m, w: Math.max(x1 - x0 + 2 * m, 60), h: Math.max(y1 - y0 + 2 * m, 60) };
}
function toWorld(evt) {
  const pt = svg.createSVGPoint();
  pt.x = evt.clientX; pt.y = evt.clientY;
  const q = pt.matrixTransform(svg.getScreenCTM().inverse());
  return [q.x, -q.y];
}

function ellipseScale() {
  const p = state.prediction;
  if (!p || !p.nodes.length || !state.view) return 1;
  const biggest = Math.max(...p.nodes.map((n) => n.ellipse95_m[0]));
  if (biggest <= 0) return 1;
  const raw = 0.04 * Math.max(state.view.w, state.view.h) / biggest;
  const e = Math.pow(10, Math.floor(Math.log10(raw)));
  return raw / e >= 5 ? 5 * e : e;
}

// --- drawing -----------------------------------------------------------------------------
function draw() {
  if (!state.scenario) return;
  const v = state.view;
  svg.setAttribute("viewBox", `${v.x0} ${-(v.y0 + v.h)} ${v.w} ${v.h}`);
  svg.innerHTML = "";
  if (state.terrain) {  // north up: the image's top row is the map's largest y
    const [tx0, tx1, ty0, ty1] = state.terrain.extent_m;
    const img = el("image", { x: tx0, y: -ty1, width: tx1 - tx0, height: ty1 - ty0,
                              preserveAspectRatio: "none", class: "terrain" }, svg);
    img.setAttribute("href", state.terrain.png);
  }
  const g = el("g", { transform: "scale(1,-1)" }, svg);
  const ns = { "vector-effect": "non-scaling-stroke" };
  for (let x = Math.ceil(v.x0 / 10) * 10; x < v.x0 + v.w; x += 10)
    el("line", { class: "grid", x1: x, y1: v.y0, x2: x, y2: v.y0 + v.h, ...ns }, g);
  for (let y = Math.ceil(v.y0 / 10) * 10; y < v.y0 + v.h; y += 10)
    el("line", { class: "grid", x1: v.x0, y1: y, x2: v.x0 + v.w, y2: y, ...ns }, g);
  const fs = Math.max(v.w, v.h) / 70;
  for (let x = Math.ceil(v.x0 / 20) * 20; x < v.x0 + v.w; x += 20)
    el("text", { x: x + 0.5, y: -(v.y0 + fs * 0.3), "font-size": fs }, svg).textContent = `${x} m`;
  for (let y = Math.ceil(v.y0 / 20) * 20; y < v.y0 + v.h; y += 20)
    el("text", { x: v.x0 + 0.5, y: -y, "font-size": fs }, svg).textContent = `${y} m`;
  const nodes = state.scenario.nodes;
  for (const n of nodes)
    el("circle", { class: "comm", cx: nodeXY(n)[0], cy: nodeXY(n)[1], r: state.comm, "stroke-width": 1, ...ns }, g);
  el("polyline", { class: "drive", points: vertices().map((p) => p.join(",")).join(" "), "stroke-width": 2, ...ns }, g);
  const s0 = state.scenario.rover.start_xy_m, r = fs * 0.5;
  el("rect", { x: s0[0] - r, y: s0[1] - r, width: 2 * r, height: 2 * r, fill: "#444" }, g);
  const scale = ellipseScale();
  $("ellipse-scale").textContent = `x${scale}`;
  const pred = state.prediction;
  nodes.forEach((n, i) => {
    const lp = launchPose(n);
    el("line", { class: "launch", x1: lp[0], y1: lp[1], x2: nodeXY(n)[0], y2: nodeXY(n)[1], "stroke-width": 1, ...ns }, g);
    if (pred && pred.nodes[i]) {
      const [a, b, ang] = pred.nodes[i].ellipse95_m;
      el("ellipse", { class: "ellipse", cx: 0, cy: 0, rx: Math.max(a * scale, 1e-3), ry: Math.max(b * scale, 1e-3),
        transform: `translate(${nodeXY(n)[0]},${nodeXY(n)[1]}) rotate(${ang})`, "stroke-width": 1.2, ...ns }, g);
    }
  });
  if (state.drag && state.drag.kind === "node") {
    const n = nodes[state.drag.index], lp = launchPose(n);
    const over = Math.hypot(nodeXY(n)[0] - lp[0], nodeXY(n)[1] - lp[1]) > LAUNCH_LIMIT_M;
    el("circle", { class: over ? "limit over" : "limit", cx: lp[0], cy: lp[1], r: LAUNCH_LIMIT_M, "stroke-width": 1.5, ...ns }, g);
  }
  if (state.mode === "node" && state.hover) {
    const near = nearestOnPath(state.hover), lp = pointAt(near.s);
    el("circle", { class: near.d > LAUNCH_LIMIT_M ? "limit over" : "limit", cx: lp[0], cy: lp[1], r: LAUNCH_LIMIT_M, "stroke-width": 1.5, ...ns }, g);
  }
  nodes.forEach((n, i) => {
    const [x, y] = nodeXY(n), h = fs * 0.9;
    el("path", { class: n.anchor ? "node anchor" : "node", d: `M${x},${y + h * 0.66} L${x - h * 0.6},${y - h * 0.4} L${x + h * 0.6},${y - h * 0.4} Z`,
      "data-kind": "node", "data-index": i, "stroke-width": 1.3, ...ns }, g);
    el("text", { x: x + h * 0.7, y: -(y + h * 0.5), "font-size": fs * 0.9 }, svg).textContent = String(i);
  });
  state.scenario.rover.waypoints_m.forEach((p, i) => {
    el("circle", { class: "wp", cx: p[0], cy: p[1], r: fs * 0.45, "data-kind": "wp", "data-index": i }, g);
  });
}

function fmt(q) { return q ? `median ${q.median_m.toFixed(4)} m   p75 ${q.p75_m.toFixed(4)} m   p95 ${q.p95_m.toFixed(4)} m` : "n/a (no node outside the anchors)"; }

function showPrediction() {
  const p = state.prediction;
  const dom = p.dominant_nodes.map((i) => `${i} (${(100 * p.nodes[i].share).toFixed(0)} %)`).join(", ");
  $("prediction").textContent =
    `rover RMSE ${fmt(p.rover_rmse)}\nnode RMSE  ${fmt(p.node_rmse)}\n` +
    (p.node_rmse_3d ? `node 3-D   ${fmt(p.node_rmse_3d)}\n` : "") +
    `dominant nodes ${dom || "n/a"}\nrover error largest on ${p.stretch_m[0].toFixed(0)}-${p.stretch_m[1].toFixed(0)} m ` +
    `of the drive (${(100 * p.stretch_share).toFixed(0)} % of its mean-square error)\n` +
    `drive ${pathLength().toFixed(1)} m, ${state.scenario.nodes.length} nodes, ${p.draws} geometry draws`;
  const rows = ["<tr><th>node</th><th>x [m]</th><th>y [m]</th><th>95 % a [m]</th><th>b [m]</th><th>share</th></tr>"];
  p.nodes.forEach((n) => rows.push(`<tr><td>${n.index}${n.anchor ? " A" : ""}</td><td>${n.xy_m[0].toFixed(1)}</td><td>${n.xy_m[1].toFixed(1)}</td>` +
    `<td>${n.ellipse95_m[0].toFixed(3)}</td><td>${n.ellipse95_m[1].toFixed(3)}</td><td>${(100 * n.share).toFixed(0)} %</td></tr>`));
  $("nodes").innerHTML = rows.join("");
}

// --- server ------------------------------------------------------------------------------
async function api(path, body) {
  const res = await fetch(path, body === undefined ? {} : {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
  });
  const isJson = (res.headers.get("content-type") || "").includes("json");
  const data = isJson ? await res.json() : await res.text();
  if (!res.ok) throw new Error(isJson ? [data.error, ...(data.problems || [])].join("\n") : data);
  return data;
}

function setStatus(text) { state.error = text || null; $("status").textContent = text || ""; }

async function requestPrediction() {
  const seq = ++state.seq;
  const t0 = state.editT0 ?? performance.now();
  try {
    const pred = await api("/api/predict", { scenario: state.scenario, draws: state.draws, seed: 0 });
    if (seq !== state.seq) return;  // a newer edit is on its way
    state.prediction = pred;
    state.predictions += 1;
    setStatus("");
    showPrediction();
    draw();
    state.lastLatencyMs = performance.now() - t0;
    state.latencies.push(state.lastLatencyMs);
    $("latency").textContent = `answered in ${state.lastLatencyMs.toFixed(0)} ms (server ${(1000 * pred.server_s).toFixed(0)} ms)`;
  } catch (e) {
    if (seq === state.seq) { setStatus(e.message); draw(); }
  }
  state.shown = seq;
}

function edited() { state.editT0 = performance.now(); draw(); requestPrediction(); }

async function load(payload) {
  state.scenario = payload.scenario;
  state.comm = payload.comm_range_m;
  state.prediction = null;
  state.terrain = null;
  $("terrain-legend").hidden = true;
  try {
    const t = await api("/api/terrain", { scenario: state.scenario, draws: 0, seed: 0 });
    state.terrain = t.terrain;
    if (t.terrain) {
      const [lo, hi] = t.terrain.height_range_m;
      $("terrain-legend").hidden = false;
      $("terrain-legend").textContent = `terrain: hillshade and contours, heights ${lo.toFixed(1)} to ${hi.toFixed(1)} m; links the ground blocks give no ranges`;
    }
  } catch (e) { setStatus(e.message); }
  $("budget").value = Math.ceil(pathLength());
  fitView();
  edited();
}

async function runJob(path, body, onDone) {
  $("progress").value = 0;
  $("progress-text").textContent = "starting";
  try {
    let job = await api(path, body);
    while (job.status === "running") {
      await new Promise((r) => setTimeout(r, 250));
      job = await api(`/api/jobs/${job.id}`);
      $("progress").value = job.fraction;
      $("progress-text").textContent = `${job.stage} ${(100 * job.fraction).toFixed(0)} %`;
    }
    if (job.status === "failed") throw new Error(job.error);
    $("progress").value = 1;
    $("progress-text").textContent = "done";
    onDone(job.result);
  } catch (e) { setStatus(e.message); $("progress-text").textContent = "failed"; }
}

function suggest(opts) {
  const body = { scenario: state.scenario, anchors: 0, add_nodes: 0, drive: false, ...opts };
  runJob("/api/suggest", body, (res) => {
    $("suggest-log").textContent = res.log.join("\n") +
      `\nobjective ${res.objective_before_m.toFixed(4)} m -> ${res.objective_after_m.toFixed(4)} m`;
    load(res);
  });
}

// --- interaction -------------------------------------------------------------------------
svg.addEventListener("pointerdown", (evt) => {
  const t = evt.target, kind = t.getAttribute && t.getAttribute("data-kind");
  const index = kind ? Number(t.getAttribute("data-index")) : -1;
  const p = toWorld(evt);
  const sc = state.scenario;
  if (state.mode === "drag" && kind) {
    state.drag = { kind, index };
    svg.setPointerCapture(evt.pointerId);
  } else if (state.mode === "waypoint") {
    sc.rover.waypoints_m.push([round(p[0]), round(p[1])]);
    edited();
  } else if (state.mode === "node") {
    const near = nearestOnPath(p);
    if (near.d > LAUNCH_LIMIT_M) { setStatus(`that point is ${near.d.toFixed(1)} m from the drive: beyond the 40 m launch limit`); return; }
    sc.nodes.push({ launch_at_distance_m: round(near.s), target_xy_m: [round(p[0]), round(p[1])] });
    edited();
  } else if (state.mode === "anchor" && kind === "node") {
    sc.nodes[index].anchor = !sc.nodes[index].anchor;
    edited();
  } else if (state.mode === "delete" && kind) {
    if (kind === "node") sc.nodes.splice(index, 1);
    else if (sc.rover.waypoints_m.length > 1) sc.rover.waypoints_m.splice(index, 1);
    edited();
  }
});
svg.addEventListener("pointermove", (evt) => {
  const p = toWorld(evt);
  state.hover = p;
  if (state.drag) {
    const sc = state.scenario, d = state.drag;
    if (d.kind === "wp") sc.rover.waypoints_m[d.index] = [round(p[0]), round(p[1])];
    else sc.nodes[d.index].target_xy_m = [round(p[0]), round(p[1])];
    draw();
  } else if (state.mode === "node") draw();
});
svg.addEventListener("pointerup", () => {
  if (state.drag) { state.drag = null; edited(); }
});
const round = (x) => Math.round(x * 1000) / 1000;

document.querySelectorAll("input[name=mode]").forEach((r) => r.addEventListener("change", () => { state.mode = r.value; draw(); }));
$("suggest-anchors").onclick = () => suggest({ anchors: Number($("k-anchors").value) });
$("suggest-nodes").onclick = () => suggest({ add_nodes: Number($("m-nodes").value) });
$("suggest-drive").onclick = () => suggest({ drive: true, budget_m: Number($("budget").value) });
$("suggest-all").onclick = () => suggest({ anchors: Number($("k-anchors").value), add_nodes: Number($("m-nodes").value),
  drive: true, budget_m: Number($("budget").value) });
$("montecarlo").onclick = () => runJob("/api/montecarlo", { scenario: state.scenario, runs: Number($("mc-runs").value), seed: 0 }, (res) => {
  const p = state.prediction;
  $("mc-result").textContent = `${res.runs} runs (seeds 0..${res.runs - 1})\n` +
    `node RMSE  MC ${fmt(res.node_rmse)}\n           predicted ${fmt(p && p.node_rmse)}\n` +
    `rover RMSE MC ${fmt(res.rover_rmse)}\n           predicted ${fmt(p && p.rover_rmse)}`;
});
$("download").onclick = async () => {
  try {
    const text = await api("/api/toml", { scenario: state.scenario });
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([text], { type: "application/toml" }));
    a.download = `${state.scenario.name || "plan"}.toml`;
    a.click();
  } catch (e) { setStatus(e.message); }
};
$("save").onclick = async () => {
  try { const r = await api("/api/save", { scenario: state.scenario, filename: $("save-name").value }); setStatus(""); $("latency").textContent = `written ${r.written}`; }
  catch (e) { setStatus(e.message); }
};
$("open-file").onchange = async (evt) => {
  const file = evt.target.files[0];
  if (!file) return;
  try { load(await api("/api/open", { toml: await file.text() })); } catch (e) { setStatus(e.message); }
};
$("scenario-select").onchange = async (evt) => { try { load(await api(`/api/scenario/${evt.target.value}`)); } catch (e) { setStatus(e.message); } };

(async function init() {
  const info = await api("/api/scenarios");
  const params = new URLSearchParams(location.search);
  const names = [...(info.initial ? ["initial"] : []), "blank", ...info.builtin];
  $("scenario-select").innerHTML = names.map((n) => `<option value="${n}">${n}</option>`).join("");
  const first = params.get("scenario") || (info.initial ? "initial" : "default");
  $("scenario-select").value = first;
  if (params.get("draws")) state.draws = Number(params.get("draws"));
  load(await api(`/api/scenario/${first}`));
})();
