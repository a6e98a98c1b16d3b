// The static page of a baked space (space.bake): the map (map.js, the explorer's module, which
// portable/web.py copies into the site) beside the mesh (view3d.js), all computed here from the
// bake's files (morph.js): no server but a static file host.
//
// Free-form: the mesh shown at a point x is the nearest landmark k's GLB with its morph target
// weights at the bilinear interpolation of k's grid at x; with a switch blend, the neighbour's
// mesh at x shows too, transparent. Shape to shape: the source's GLB with the weights of its
// edge towards a neighbour, linear in t.
//
// window.bake, for tests and benchmarks: ready, errors, moveTo(x, y), edge(source, target, t),
// setBlend(b) (each a promise of state() once the mesh is drawn), state(), positions("shown" |
// "ghost"), shown(), mapToClient(p), lastDragMs and dragMs (script time of each move, a pointer
// event's, the t slider's or a moveTo/edge call's, to the new mesh drawn).
import { SpaceMap } from "./map.js";
import { boundary, clampToHull, edgeArray, edgeWeights, ghostOpacity, gridArray, gridWeights, palette } from "./morph.js";
import { View3D } from "./view3d.js";

const $ = (id) => document.getElementById(id);
const BLENDS = [[0.02, "narrow"], [0.05, "medium"], [0.1, "wide"]]; // the explorer's, up to the bake's band
const PLAY_MS = 1500; // a shape to shape from t = 0 to 1
const MAX_TRAIL = 4000;

const state = {
  sp: null,
  mode: "walk", // "walk": free-form at point; "edge": shape to shape from source to target at t
  point: [0, 0], landmark: 0, weights: new Float32Array(0),
  ghost: null, // {landmark, opacity, weights} of the neighbour's mesh shown, or null
  blend: 0, // half-width of the band (of the diameter)
  source: null, target: null, t: 0, playing: false,
  trail: [],
};
const data = new Map(); // k -> {grid: Float32Array, edges: Map(J -> {samples, w: Float32Array})}
const loading = new Map(); // k -> promise of landmark k loaded (its GLB and its weights)
let seq = 0; // the latest update; an older one still loading gives way

const bake = {
  ready: false, errors: [], lastDragMs: null, dragMs: [],
  moveTo: (x, y) => walkTo([x, y], performance.now()), // its script time is a drag's too
  edge: (source, target, t) => edgeTo(source, target, t, performance.now()),
  setBlend: (b) => setBlend(b),
  state: () => ({
    mode: state.mode, landmark: state.landmark, point: [...state.point], weights: Array.from(state.weights),
    ghost: state.ghost && { landmark: state.ghost.landmark, opacity: state.ghost.opacity, weights: Array.from(state.ghost.weights) },
    blend: state.blend, source: state.source, target: state.target, t: state.t, playing: state.playing,
    loaded: [...data.keys()].sort((a, b) => a - b),
  }),
  /** The shown mesh's (or the ghost's) vertices in its GLB's frame, flat [x, y, z, ...]. */
  positions: (which = "shown") => {
    const k = which === "ghost" ? state.ghost && state.ghost.landmark : state.landmark;
    return k === null ? null : Array.from(view.positions(k));
  },
  /** What the 3D view draws: [{landmark, opacity, weights}] of each visible mesh. */
  shown: () => view.visible(),
  mapToClient: (p) => map.toClient(p),
  mapDraws: () => map.draws,
};
window.bake = bake;

// -- errors ----------------------------------------------------------------------------------
function showError(msg) {
  const b = $("banner");
  b.textContent = msg;
  b.classList.remove("hidden");
  $("status").textContent = "error";
  bake.errors.push(msg);
}
window.addEventListener("error", (e) => showError(String(e.message || e)));
window.addEventListener("unhandledrejection", (e) => showError(String(e.reason && e.reason.message || e.reason)));

// -- loading ---------------------------------------------------------------------------------
async function fetchOk(url, what) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: ${r.status} ${r.statusText} (${what})`);
  return r;
}

/** Landmark k's GLB and weights, loaded once (a promise). */
function need(k) {
  if (!loading.has(k)) {
    const lm = state.sp.landmarks[k];
    const p = Promise.all([
      fetchOk(lm.data, "its weights").then((r) => r.arrayBuffer()),
      view.load(k, lm.glb, lm.modes, lm.normalization || null),
    ]).then(([bin]) => {
      const edges = new Map(lm.edges.map((e) => [e.to, { samples: e.samples, w: edgeArray(bin, lm, e) }]));
      data.set(k, { grid: gridArray(bin, lm), edges });
    });
    p.catch(() => loading.delete(k)); // a later use tries again
    loading.set(k, p);
  }
  return loading.get(k);
}

// -- the views -------------------------------------------------------------------------------
const view = new View3D($("view"));
let map = null;

function resized() {
  view.resize();
  if (map && map.resize()) map.draw();
}
new ResizeObserver(resized).observe($("view"));
new ResizeObserver(resized).observe($("map"));

function names(k) { return state.sp.names[k]; }

/** Draw what state says (its landmarks loaded): the mesh, the map, the labels; t0 a pointer
 * event's time (then the script time of this move is recorded). */
function draw(t0) {
  const g = state.ghost;
  view.show(state.landmark, state.weights, g && { k: g.landmark, weights: g.weights, opacity: g.opacity });
  map.draw();
  const [x, y] = state.point;
  if (state.mode === "edge") {
    $("label").textContent = `${names(state.source)} → ${names(state.target)}`;
    $("status").textContent = `${names(state.source)} → ${names(state.target)}, t = ${state.t.toFixed(3)}`;
  } else {
    $("label").textContent = names(state.landmark) + (g ? ` · ${names(g.landmark)}` : "");
    $("status").textContent = `${names(state.landmark)} at (${x.toFixed(3)}, ${y.toFixed(3)})`;
  }
  if (t0 !== undefined) {
    bake.lastDragMs = performance.now() - t0;
    bake.dragMs.push(bake.lastDragMs);
    if (bake.dragMs.length > 10000) bake.dragMs.splice(0, 5000);
  }
}

/** Run `apply` (which sets state from the loaded data, then draws) once the landmarks ks are
 * loaded: at once when they are, else after their loads, unless a later update came meanwhile. */
async function when(ks, apply) {
  const my = ++seq;
  if (!ks.every((k) => data.has(k))) {
    $("status").textContent = `loading ${ks.filter((k) => !data.has(k)).map(names).join(", ")}…`;
    await Promise.all(ks.map(need));
    if (my !== seq) return bake.state();
  }
  apply();
  return bake.state();
}

// -- free-form -------------------------------------------------------------------------------
function walkTo(p, t0, trail = true) {
  const sp = state.sp;
  const x = clampToHull(sp.hull, [Number(p[0]), Number(p[1])]);
  const b = boundary(sp.positions, x);
  const a = b.l >= 0 ? ghostOpacity(b.dist, state.blend * sp.diameter) : 0;
  const ks = a > 0 ? [b.k, b.l] : [b.k];
  return when(ks, () => {
    const lm = sp.landmarks[b.k];
    state.mode = "walk"; state.source = null; state.target = null; stopPlay();
    state.point = x; state.landmark = b.k;
    state.weights = gridWeights(lm.grid, data.get(b.k).grid, lm.modes, x);
    if (a > 0) {
      const gl = sp.landmarks[b.l];
      state.ghost = { landmark: b.l, opacity: a, weights: gridWeights(gl.grid, data.get(b.l).grid, gl.modes, x) };
    } else state.ghost = null;
    if (trail) {
      state.trail.push(x);
      if (state.trail.length > MAX_TRAIL) state.trail.splice(0, MAX_TRAIL / 2);
    }
    if ($("source").value !== String(b.k)) syncEdgeControls();
    draw(t0);
  });
}

function resetTo(k) {
  state.trail = [];
  return walkTo(state.sp.positions[k]);
}

function setBlend(b) {
  state.blend = Math.min(Math.max(Number(b) || 0, 0), state.sp.band);
  const sel = $("blend");
  if (Number(sel.value) !== state.blend) {
    if (![...sel.options].some((o) => Number(o.value) === state.blend)) sel.add(new Option(String(state.blend), String(state.blend)));
    sel.value = String(state.blend);
  }
  return state.mode === "walk" ? walkTo(state.point, undefined, false) : Promise.resolve(bake.state());
}

// -- shape to shape --------------------------------------------------------------------------
function neighbours(k) { return state.sp.landmarks[k].edges.map((e) => e.to); }

function edgeTo(source, target, t, t0) {
  const sp = state.sp;
  source = Number(source); target = Number(target); t = Math.min(Math.max(Number(t), 0), 1);
  if (!neighbours(source).includes(target)) {
    return Promise.reject(new Error(`${names(source)} and ${names(target)} share no edge`));
  }
  return when([source], () => {
    const lm = sp.landmarks[source], e = data.get(source).edges.get(target);
    const a = sp.positions[source], b = sp.positions[target];
    state.mode = "edge"; state.source = source; state.target = target; state.t = t;
    state.point = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
    state.landmark = source; state.ghost = null; state.trail = [];
    state.weights = edgeWeights(e.w, e.samples, lm.modes, t);
    syncEdgeControls();
    draw(t0);
  });
}

/** The shape to shape's controls show its source, target and t; while walking, the landmark
 * shown as the source to be and its neighbours as the targets. */
function syncEdgeControls() {
  const src = $("source"), tgt = $("target"), k = state.source !== null ? state.source : state.landmark;
  src.value = String(k);
  const ns = neighbours(k);
  if ([...tgt.options].map((o) => Number(o.value)).join() !== ns.join()) {
    tgt.replaceChildren(...ns.map((j) => new Option(names(j), String(j))));
  }
  if (state.target !== null) tgt.value = String(state.target);
  $("t").value = String(state.mode === "edge" ? state.t : 0);
}

function setSource(k) {
  const ns = neighbours(k);
  if (!ns.length) return walkTo(state.sp.positions[k]);
  const target = ns.includes(state.target) && state.source === k ? state.target : ns[0];
  return edgeTo(k, target, 0);
}

function stopPlay() { state.playing = false; $("play").textContent = "play"; }

function play() {
  if (state.mode !== "edge") return;
  state.playing = true; $("play").textContent = "pause";
  const t0 = state.t >= 1 ? 0 : state.t, start = performance.now();
  const { source, target } = state;
  const tick = (now) => {
    if (!state.playing || state.mode !== "edge" || state.source !== source || state.target !== target) return;
    const t = Math.min(t0 + (now - start) / PLAY_MS, 1);
    edgeTo(source, target, t).then(() => {
      if (!state.playing) return; // paused meanwhile
      if (t < 1) requestAnimationFrame(tick); else stopPlay();
    }).catch((e) => { stopPlay(); showError(e.message); });
  };
  requestAnimationFrame(tick);
}

function onClick(k, p) {
  if (k === null) { walkTo(p).catch((e) => showError(e.message)); return; }
  if (state.mode === "edge" && state.source !== null && k !== state.source && neighbours(state.source).includes(k)) {
    edgeTo(state.source, k, 0).then(play).catch((e) => showError(e.message));
  } else setSource(k).catch((e) => showError(e.message));
}

// -- controls --------------------------------------------------------------------------------
function wireControls() {
  const sp = state.sp;
  const blend = $("blend");
  for (const [b, name] of BLENDS) if (b <= sp.band + 1e-9) blend.add(new Option(name, String(b)));
  if (sp.band > 0 && !BLENDS.some(([b]) => Math.abs(b - sp.band) < 1e-9)) blend.add(new Option(`widest (${sp.band})`, String(sp.band)));
  blend.addEventListener("change", () => setBlend(Number(blend.value)).catch((e) => showError(e.message)));
  sp.names.forEach((n, k) => {
    $("resetSel").add(new Option(n, String(k)));
    $("source").add(new Option(n, String(k)));
  });
  $("resetBtn").addEventListener("click", () => resetTo(Number($("resetSel").value)).catch((e) => showError(e.message)));
  $("fit").addEventListener("click", () => map.fit());
  $("source").addEventListener("change", () => { stopPlay(); setSource(Number($("source").value)).catch((e) => showError(e.message)); });
  $("target").addEventListener("change", () => {
    stopPlay();
    const k = state.mode === "edge" ? state.source : state.landmark;
    edgeTo(k, Number($("target").value), state.mode === "edge" ? state.t : 0).catch((e) => showError(e.message));
  });
  $("t").addEventListener("input", () => {
    const t0 = performance.now();
    stopPlay();
    if (state.mode !== "edge") {
      edgeTo(state.landmark, Number($("target").value), Number($("t").value), t0).catch((e) => showError(e.message));
    } else edgeTo(state.source, state.target, Number($("t").value), t0).catch((e) => showError(e.message));
  });
  $("play").addEventListener("click", () => {
    if (state.playing) { stopPlay(); return; }
    if (state.mode !== "edge") {
      edgeTo(state.landmark, Number($("target").value), 0).then(play).catch((e) => showError(e.message));
      return;
    }
    play();
  });
}

// -- start -----------------------------------------------------------------------------------
function pct(x) { return `${(100 * x).toFixed(2)}%`; }

async function start() {
  const sp = await (await fetchOk("space.json", "the bake's manifest")).json();
  if (sp.format !== "shapespace-bake" || sp.version !== 1) throw new Error(`space.json: not a shapespace bake of version 1 (${sp.format} ${sp.version})`);
  state.sp = sp;
  document.title = `shapespace · ${sp.space}`;
  $("title").textContent = `${sp.space} · ${sp.names.length} landmarks`;
  if (sp.error) {
    $("about").textContent = `Baked: the mesh at a point is within ${pct(sp.error.median)} (median), ${pct(sp.error.p99)} (99th percentile), ` +
      `${pct(sp.error.max)} (max) of its bounding-box diagonal of the space's own, at ${sp.error.points} points.`;
  }
  map = new SpaceMap($("map"), $("thumb"), sp, {
    marks: () => state, // source and target: landmarks
    onWalk: (p, t0) => { stopPlay(); walkTo(p, t0).catch((e) => showError(e.message)); },
    onClick,
    thumbUrl: (k) => sp.landmarks[k].thumb,
    colors: sp.colors || palette(sp.names.length), // "#rrggbb" or [r, g, b]
    segment: true,
  });
  wireControls();
  map.fit();
  state.point = sp.positions[0];
  await resetTo(0);
  view.frame(0);
  view.render();
  syncEdgeControls();
  bake.ready = true;
  // the other landmarks in the background, nearest first, one at a time
  const p0 = sp.positions[0];
  const order = sp.names.map((_, k) => k).sort((a, b) =>
    Math.hypot(sp.positions[a][0] - p0[0], sp.positions[a][1] - p0[1]) - Math.hypot(sp.positions[b][0] - p0[0], sp.positions[b][1] - p0[1]));
  for (const k of order) await need(k).catch((e) => showError(e.message));
}
start().catch((e) => showError(`Could not start: ${e.message}`));
