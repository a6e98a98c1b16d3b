// The shapespace explorer page: a 2D map of the space (canvas) beside a 3D view (three.js).
// All heavy work happens on the server; this file draws and sends pointer positions.
import * as THREE from "three";
import { OrbitControls } from "/vendor/OrbitControls.js";

const $ = (id) => document.getElementById(id);
const state = {
  space: null, session: null, landmark: 0, point: [0, 0], trail: [],
  source: null, target: null, frames: [], frameIndex: 0, playing: false,
  view: { scale: 1, cx: 0, cy: 0 }, faces: {}, inflight: false, pending: null,
  latencies: [], serverMs: [], drawMs: [], version: 0, vertexSum: 0, shownLandmark: null, mapDraws: 0, errors: [], playFps: null,
};
window.explorer = state; // read by the tests and the latency benchmark

// -- server access -----------------------------------------------------------------------------
function showError(msg) {
  const b = $("banner");
  b.textContent = msg;
  b.classList.remove("hidden");
  $("status").textContent = "error";
  state.errors.push(msg);
}
function clearError() { $("banner").classList.add("hidden"); }

async function request(path, body) {
  let r;
  try {
    r = await fetch(path, body === undefined ? {} : {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    });
  } catch (e) {
    showError("The shapespace server is not reachable (stopped?). Restart `shapespace explore` and reload.");
    throw e;
  }
  if (!r.ok) {
    let msg = `${r.status} ${r.statusText}`;
    try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
    showError(`Request failed: ${msg}`);
    throw new Error(msg);
  }
  clearError();
  return r;
}

// binary replies: uint32 n | n bytes JSON | pad to 4 | float32 vertices
function parsePayload(buf) {
  const n = new DataView(buf).getUint32(0, true);
  const meta = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const off = 4 + n + ((4 - ((4 + n) % 4)) % 4);
  return { meta, vertices: new Float32Array(buf, off) };
}

// -- 3D view ---------------------------------------------------------------------------------
const viewEl = $("view");
// no MSAA: on software WebGL (headless, remote boxes) it multiplies the cost of every frame
const renderer = new THREE.WebGLRenderer({ antialias: false });
renderer.setPixelRatio(1);
renderer.setSize(viewEl.clientWidth, viewEl.clientHeight);
viewEl.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xffffff);
const camera = new THREE.PerspectiveCamera(30, viewEl.clientWidth / viewEl.clientHeight, 0.01, 50);
camera.position.set(-1.4, 1.0, -2.0);
const controls = new OrbitControls(camera, renderer.domElement);
controls.addEventListener("change", render3d);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8088a0, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(-1, 2, -1.5);
camera.add(sun);
scene.add(camera);
// Lambert shading: a cheap fragment shader keeps software WebGL (headless, remote) at 30 fps
const material = new THREE.MeshLambertMaterial({ color: 0xbfc7d9, side: THREE.DoubleSide });
const mesh = new THREE.Mesh(new THREE.BufferGeometry(), material);
scene.add(mesh);
const cloud = new THREE.Points(new THREE.BufferGeometry(), new THREE.PointsMaterial({ color: 0xd0402a, size: 0.012 }));
cloud.visible = false;
scene.add(cloud);

function render3d() { renderer.render(scene, camera); }

async function facesOf(k) {
  if (!state.faces[k]) {
    const r = await request(`/api/faces/${k}`);
    state.faces[k] = new Uint32Array(await r.arrayBuffer());
  }
  return state.faces[k];
}

function fingerprint(vertices, landmark) { // a cheap fingerprint of the shown vertices (read by the tests)
  let sum = 0;
  for (let i = 0; i < vertices.length; i += 7) sum += vertices[i] * ((i % 13) + 1);
  state.vertexSum = sum;
  state.shownLandmark = landmark;
}

async function showVertices(vertices, landmark) {
  const g = mesh.geometry;
  if (g.userData.landmark !== landmark || g.attributes.position?.count * 3 !== vertices.length) {
    const ng = new THREE.BufferGeometry();
    ng.setIndex(new THREE.BufferAttribute(await facesOf(landmark), 1));
    ng.setAttribute("position", new THREE.BufferAttribute(new Float32Array(vertices), 3));
    ng.userData.landmark = landmark;
    mesh.geometry.dispose();
    mesh.geometry = ng;
  } else {
    g.attributes.position.array.set(vertices);
    g.attributes.position.needsUpdate = true;
  }
  const td = performance.now();
  mesh.geometry.computeVertexNormals();
  mesh.geometry.computeBoundingSphere();
  $("label").textContent = state.space.names[landmark];
  fingerprint(vertices, landmark);
  state.version += 1;
  render3d();
  state.drawMs.push(performance.now() - td);
}

async function updateCloud() {
  if (!cloud.visible) return;
  const r = await request(`/api/cloud?x=${state.point[0]}&y=${state.point[1]}`);
  const { vertices } = parsePayload(await r.arrayBuffer());
  cloud.geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(vertices), 3));
  render3d();
}

// -- map -------------------------------------------------------------------------------------
const map = $("map");
const ctx = map.getContext("2d");
let cellLayer = null, cellKey = "";
const palette = (i) => `hsl(${(i * 222.5) % 360}, 55%, 82%)`;

function toScreen(p) {
  const v = state.view;
  return [map.width / 2 + (p[0] - v.cx) * v.scale, map.height / 2 - (p[1] - v.cy) * v.scale];
}
function toSpace(x, y) {
  const v = state.view;
  return [(x - map.width / 2) / v.scale + v.cx, -(y - map.height / 2) / v.scale + v.cy];
}
function fitView() {
  const P = state.space.positions;
  const xs = P.map((p) => p[0]), ys = P.map((p) => p[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  state.view = { scale: (map.width - 70) / Math.max(x1 - x0, y1 - y0), cx: (x0 + x1) / 2, cy: (y0 + y1) / 2 };
  cellLayer = null;
  drawMap();
}
function insideHull(p) {
  const H = state.space.hull.map((i) => state.space.positions[i]);
  for (let i = 0; i < H.length; i++) {
    const a = H[i], b = H[(i + 1) % H.length];
    if ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) < -1e-12) return false;
  }
  return true;
}
function heatColor(u) { // viridis-like, u in [0, 1]
  const s = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const t = Math.min(Math.max(u, 0), 1) * 4, i = Math.min(Math.floor(t), 3), w = t - i;
  return `rgb(${s[i].map((c, k) => Math.round(c * (1 - w) + s[i + 1][k] * w)).join(",")})`;
}
function buildCells() {
  const key = JSON.stringify(state.view) + $("heat").checked;
  if (cellLayer && key === cellKey) return;
  cellKey = key;
  cellLayer = document.createElement("canvas");
  cellLayer.width = map.width; cellLayer.height = map.height;
  const c = cellLayer.getContext("2d");
  const sp = state.space, heat = sp.heat.phi;
  if ($("heat").checked && heat) {
    const lo = Math.min(...heat), hi = Math.max(...heat);
    sp.fem.elements.forEach((e, f) => {
      c.fillStyle = c.strokeStyle = heatColor((heat[f] - lo) / (hi - lo || 1));
      c.beginPath();
      e.forEach((n, k) => { const [x, y] = toScreen(sp.fem.nodes[n]); k ? c.lineTo(x, y) : c.moveTo(x, y); });
      c.closePath(); c.fill(); c.stroke();
    });
    return;
  }
  const img = c.createImageData(map.width, map.height);
  const rgb = sp.names.map((_, i) => {
    const t = document.createElement("canvas").getContext("2d");
    t.fillStyle = palette(i); t.fillRect(0, 0, 1, 1);
    return t.getImageData(0, 0, 1, 1).data;
  });
  const P = sp.positions;
  for (let y = 0; y < map.height; y++) {
    for (let x = 0; x < map.width; x++) {
      const p = toSpace(x + 0.5, y + 0.5);
      if (!insideHull(p)) continue;
      let best = 0, bd = Infinity;
      for (let k = 0; k < P.length; k++) {
        const d = (P[k][0] - p[0]) ** 2 + (P[k][1] - p[1]) ** 2;
        if (d < bd) { bd = d; best = k; }
      }
      const o = 4 * (y * map.width + x);
      img.data.set([rgb[best][0], rgb[best][1], rgb[best][2], 255], o);
    }
  }
  c.putImageData(img, 0, 0);
}
function dot(p, r, fill, stroke) {
  const [x, y] = toScreen(p);
  ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI);
  ctx.fillStyle = fill; ctx.fill();
  if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke(); }
}
function drawMap() {
  const sp = state.space;
  buildCells();
  ctx.clearRect(0, 0, map.width, map.height);
  ctx.drawImage(cellLayer, 0, 0);
  ctx.strokeStyle = "#666"; ctx.lineWidth = 1;
  for (const [i, j] of sp.edges) {
    const a = toScreen(sp.positions[i]), b = toScreen(sp.positions[j]);
    ctx.beginPath(); ctx.moveTo(...a); ctx.lineTo(...b); ctx.stroke();
  }
  if (state.trail.length > 1) {
    ctx.strokeStyle = "rgba(20,20,20,0.7)"; ctx.lineWidth = 2; ctx.beginPath();
    state.trail.forEach((p, k) => { const [x, y] = toScreen(p); k ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
    ctx.stroke();
  }
  ctx.font = "11px system-ui"; ctx.fillStyle = "#111";
  sp.positions.forEach((p, k) => {
    dot(p, 4, "#222");
    const [x, y] = toScreen(p);
    const w = ctx.measureText(sp.names[k]).width; // names stay inside the canvas
    ctx.fillStyle = "#111"; ctx.fillText(sp.names[k], x + 6 + w < map.width - 2 ? x + 6 : x - 6 - w, y - 6);
  });
  if (state.source !== null) dot(sp.positions[state.source], 7, "#2c5be6", "#000");
  if (state.target !== null) dot(state.target, 7, "#e02a2a", "#000");
  dot(state.point, 6, "#fff", "#000");
  dot(state.point, 3, "#000");
  state.mapDraws += 1;
}

// -- interaction -----------------------------------------------------------------------------
function landmarkAt(sx, sy) {
  let best = null, bd = 10 * 10;
  state.space.positions.forEach((p, k) => {
    const [x, y] = toScreen(p);
    const d = (x - sx) ** 2 + (y - sy) ** 2;
    if (d < bd) { bd = d; best = k; }
  });
  return best;
}

async function applyReply(r, t0) {
  const { meta, vertices } = parsePayload(await r.arrayBuffer());
  state.landmark = meta.landmark;
  state.point = meta.point;
  await showVertices(vertices, meta.landmark);
  if (t0 !== undefined) {
    state.latencies.push(performance.now() - t0);
    if (meta.server_ms !== undefined) state.serverMs.push(meta.server_ms);
  }
  $("status").textContent = `${state.space.names[meta.landmark]} at (${meta.point[0].toFixed(3)}, ${meta.point[1].toFixed(3)})`;
  drawMap();
  updateCloud();
  return meta;
}

async function moveTo(p, t0) {
  // one move in flight per tab; the latest position waits and goes next (a flood collapses)
  if (state.inflight) { state.pending = [p, t0]; return; }
  state.inflight = true;
  try {
    const r = await request("/api/move", { session: state.session, x: p[0], y: p[1] });
    const meta = await applyReply(r, t0);
    state.trail.push(meta.point);
    updateWalkJson();
  } catch (e) { /* shown in the banner */ }
  state.inflight = false;
  if (state.pending) { const [q, t] = state.pending; state.pending = null; moveTo(q, t); }
}

async function resetTo(k) {
  stopPlay();
  const r = await request("/api/reset", { session: state.session, landmark: k });
  await applyReply(r);
  state.trail = [state.point];
  updateWalkJson();
}

async function deformTo(target) {
  stopPlay();
  const body = { session: state.session, source: state.source,
                 target: typeof target === "number" ? target : target };
  const meta = await (await request("/api/deform", body)).json();
  state.target = meta.target;
  state.frames = [];
  drawMap();
  // fetch every frame and its normals up front: playback then only uploads two arrays a frame
  const tmp = new THREE.BufferGeometry();
  tmp.setIndex(new THREE.BufferAttribute(await facesOf(state.source), 1));
  state.normals = [];
  for (let i = 0; i < meta.frames; i++) {
    const r = await request(`/api/frame?session=${state.session}&i=${i}`);
    const v = parsePayload(await r.arrayBuffer()).vertices;
    tmp.setAttribute("position", new THREE.BufferAttribute(v, 3));
    tmp.computeVertexNormals();
    state.frames.push(v);
    state.normals.push(tmp.attributes.normal.array.slice());
  }
  tmp.dispose();
  $("scrub").max = meta.frames - 1; $("scrub").disabled = false; $("play").disabled = false;
  play();
}

function showFrame(i) {
  state.frameIndex = i;
  $("scrub").value = i;
  const g = mesh.geometry;
  if (g.userData.landmark === state.source && g.attributes.normal && g.attributes.position.count * 3 === state.frames[i].length) {
    g.attributes.position.array.set(state.frames[i]);
    g.attributes.normal.array.set(state.normals[i]);
    g.attributes.position.needsUpdate = true;
    g.attributes.normal.needsUpdate = true;
    fingerprint(state.frames[i], state.source);
    state.version += 1;
    render3d();
  } else {
    showVertices(state.frames[i], state.source);
  }
}
function stopPlay() { state.playing = false; $("play").textContent = "play"; }
function play() {
  if (!state.frames.length) return;
  state.playing = true; $("play").textContent = "pause";
  // frame index from the clock at 30 frames per second (a late tick catches up, never drifts)
  const start = performance.now();
  let shownIdx = -1, shown = 0, first = null, last = null;
  const tick = (now) => {
    if (!state.playing) return;
    const i = Math.min(Math.floor(((now - start) * 30) / 1000), state.frames.length - 1);
    if (i !== shownIdx) {
      showFrame(i); shownIdx = i; shown += 1;
      if (first === null) first = now;
      last = now;
    }
    if (i < state.frames.length - 1) requestAnimationFrame(tick);
    else {
      state.playFps = last > first ? (shown - 1) / ((last - first) / 1000) : null;
      state.playFrames = shown;
      stopPlay();
    }
  };
  requestAnimationFrame(tick);
}

let drag = null;
map.addEventListener("pointerdown", (ev) => {
  const [cx, cy] = toScreen(state.point);
  const onPoint = (cx - ev.offsetX) ** 2 + (cy - ev.offsetY) ** 2 < 12 * 12;
  drag = { x: ev.offsetX, y: ev.offsetY, moved: false, mode: onPoint ? "walk" : "pan", view: { ...state.view } };
  $("thumb").classList.add("hidden");
  map.setPointerCapture(ev.pointerId);
});
map.addEventListener("pointermove", (ev) => {
  const t0 = performance.now();
  if (!drag) {
    const k = landmarkAt(ev.offsetX, ev.offsetY);
    const th = $("thumb");
    if (k !== null) {
      th.src = `/api/thumb/${k}.png`;
      th.style.left = `${ev.offsetX + 20}px`; th.style.top = `${ev.offsetY + 10}px`;
      th.classList.remove("hidden");
    } else th.classList.add("hidden");
    return;
  }
  if (Math.abs(ev.offsetX - drag.x) + Math.abs(ev.offsetY - drag.y) > 3) drag.moved = true;
  if (!drag.moved) return;
  if (drag.mode === "walk") {
    stopPlay();
    moveTo(toSpace(ev.offsetX, ev.offsetY), t0);
  } else {
    state.view.cx = drag.view.cx - (ev.offsetX - drag.x) / state.view.scale;
    state.view.cy = drag.view.cy + (ev.offsetY - drag.y) / state.view.scale;
    drawMap();
  }
});
map.addEventListener("pointerup", (ev) => {
  const d = drag; drag = null;
  if (!d || d.moved) return;
  const k = landmarkAt(ev.offsetX, ev.offsetY);
  if (state.source === null || (k !== null && state.target !== null)) {
    if (k === null) return;
    state.source = k; state.target = null;
    resetTo(k);
  } else {
    deformTo(k !== null ? k : toSpace(ev.offsetX, ev.offsetY));
  }
});
map.addEventListener("wheel", (ev) => {
  ev.preventDefault();
  const before = toSpace(ev.offsetX, ev.offsetY);
  state.view.scale *= Math.exp(-ev.deltaY * 0.001);
  const after = toSpace(ev.offsetX, ev.offsetY);
  state.view.cx += before[0] - after[0]; state.view.cy += before[1] - after[1];
  drawMap();
}, { passive: false });

$("heat").addEventListener("change", () => { cellLayer = null; drawMap(); });
$("fit").addEventListener("click", fitView);
$("resetBtn").addEventListener("click", () => resetTo(Number($("resetSel").value)));
$("scrub").addEventListener("input", () => { stopPlay(); showFrame(Number($("scrub").value)); });
$("play").addEventListener("click", () => (state.playing ? stopPlay() : play()));
$("cloud").addEventListener("change", () => { cloud.visible = $("cloud").checked; updateCloud(); render3d(); });
$("expObj").addEventListener("click", () => { location.href = `/api/export/mesh?session=${state.session}&format=obj`; });
$("expGlb").addEventListener("click", () => { location.href = `/api/export/mesh?session=${state.session}&format=glb`; });
function walkJson() {
  return JSON.stringify({ format: "shapespace-walk", points: state.trail, steps: 180 });
}
function updateWalkJson() { $("walkJson").value = walkJson(); }
$("copyWalk").addEventListener("click", async () => {
  updateWalkJson();
  try { await navigator.clipboard.writeText(walkJson()); $("status").textContent = "walk JSON copied"; }
  catch (e) { $("walkJson").select(); }
});
$("expWalk").addEventListener("click", async () => {
  if (state.trail.length < 2) { showError("Walk first: drag the black point."); return; }
  const r = await request("/api/export/walk", { points: state.trail, steps: 180 });
  const a = document.createElement("a");
  a.href = URL.createObjectURL(await r.blob()); a.download = "walk.zip"; a.click();
});

// -- start -----------------------------------------------------------------------------------
async function start() {
  state.space = await (await request("/api/space")).json();
  $("title").textContent = `${state.space.names.length} landmarks · ${state.space.generator}`;
  state.space.names.forEach((n, k) => {
    const o = document.createElement("option"); o.value = k; o.textContent = n; $("resetSel").appendChild(o);
  });
  if (!state.space.heat.phi) $("heat").disabled = true;
  const r = await request("/api/session", { landmark: 0 });
  const { meta } = parsePayload(r.clone ? await r.clone().arrayBuffer() : new ArrayBuffer(8));
  state.session = meta.session;
  fitView();
  await applyReply(r);
  state.trail = [state.point];
  updateWalkJson();
  // the server going away is noticed within seconds, not at the next click
  setInterval(async () => {
    try { const h = await fetch("/api/health"); if (h.ok && state.errors.length) clearError(); }
    catch (e) { showError("The shapespace server is not reachable (stopped?). Restart `shapespace explore` and reload."); }
  }, 3000);
}
start().catch((e) => showError(`Could not start: ${e.message}`));
