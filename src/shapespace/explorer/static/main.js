// The shapespace explorer page: a 2D map of the space (map.js) beside a 3D view (view3d.js).
// All heavy work happens on the server (api.js); this module holds the app state and wires
// the controls. Measurements for tests and benchmarks live apart, in metrics.js.
import * as api from "./api.js";
import { SpaceMap } from "./map.js";
import { checkGltf, metrics } from "./metrics.js";
import { View3D } from "./view3d.js";

const $ = (id) => document.getElementById(id);
const PLAY_FPS = 60; // a deformation's frames, one per display refresh

const state = {
  space: null, session: null,
  landmark: 0, point: [0, 0], trail: [], // the free-form walk
  source: null, target: null, // shape to shape: a landmark, and a landmark's or any point
  frames: [], normals: [], playing: false, // the precomputed deformation
  inflight: false, pending: null, // one move in flight; the latest pointer position waits
  detail: false, // the session's flow preserves the mesh's detail
  blend: null, // half-width of the cross-fade band at Voronoi boundaries (of the space's diameter)
  ghost: null, // {landmark, name, opacity} of the neighbouring cell's mesh shown, or null
  located: null, // {name, point, landmark, ratio, inside} of the last mesh file located, or null
};

// read-only views for tests, benchmarks and the screenshot script
window.shapespace = {
  metrics, checkGltf,
  state: () => ({ session: state.session, landmark: state.landmark, point: [...state.point],
                  trail: state.trail.map((p) => [...p]), source: state.source, target: state.target,
                  frames: state.frames.length, playing: state.playing, inflight: state.inflight,
                  detail: state.detail, blend: state.blend, ghost: state.ghost && { ...state.ghost },
                  located: state.located && { ...state.located } }),
  /** Viewport (client) coordinates of the space point p on the map. */
  mapToClient: (p) => map.toClient(p),
  /** The names the map drew last, [{k, name, left, top, width, height}] in canvas pixels. */
  mapLabels: () => map.labels.map((b) => ({ ...b })),
  /** The map's view: {scale (canvas pixels per space unit), cx, cy (the space point at its center)}. */
  mapView: () => ({ ...map.view }),
};

// -- errors ----------------------------------------------------------------------------------
function showError(msg) {
  const b = $("banner");
  b.textContent = msg;
  b.classList.remove("hidden");
  $("status").textContent = "error";
  metrics.errors.push(msg);
}
function clearError() { $("banner").classList.add("hidden"); }
api.onStatus({
  error: showError, ok: clearError,
  progress: (op, done, total) => {
    $("status").textContent = `${op === "export" ? "exporting" : "deforming"}… ${total ? Math.min(99, Math.round((100 * done) / total)) + "%" : done}`;
  },
});

// -- views -----------------------------------------------------------------------------------
const view = new View3D($("view"));
let map = null; // made once the space is known

// the canvases' sizes come from the layout (style.css): their pixels follow it
function resized() {
  view.resize();
  if (map && map.resize()) map.draw();
}
new ResizeObserver(resized).observe($("view"));
new ResizeObserver(resized).observe($("map"));
window.addEventListener("resize", resized);

async function show(vertices, landmark, ghost = null) {
  const faces = await api.faces(landmark);
  const g = ghost && { ...ghost, faces: await api.faces(ghost.landmark) };
  $("label").textContent = state.space.names[landmark] + (g ? ` · ${state.space.names[g.landmark]}` : "");
  view.show(vertices, landmark, faces, g);
}

async function updateCloud() {
  if (!view.cloudVisible) return;
  view.setCloud(await api.cloud(state.point));
}

function setStatus(meta) {
  $("status").textContent = `${state.space.names[meta.landmark]} at (${meta.point[0].toFixed(3)}, ${meta.point[1].toFixed(3)})`;
}

// -- free-form walk --------------------------------------------------------------------------
async function apply({ meta, vertices, ghost }, t0) {
  state.landmark = meta.landmark;
  state.point = meta.point;
  state.ghost = meta.ghost || null;
  await show(vertices, meta.landmark, meta.ghost ? { ...meta.ghost, vertices: ghost } : null);
  if (t0 !== undefined) {
    metrics.latencies.push(performance.now() - t0);
    if (meta.server_ms !== undefined) metrics.serverMs.push(meta.server_ms);
  }
  setStatus(meta);
  map.draw();
  updateCloud().catch(() => { /* shown in the banner */ });
  return meta;
}

async function moveTo(p, t0) {
  // one move in flight per tab; the latest position waits and goes next (a flood collapses)
  if (state.inflight) { state.pending = [p, t0]; return; }
  state.inflight = true;
  try {
    const meta = await apply(await api.move(p), t0);
    state.trail.push(meta.point);
    updateWalkJson();
  } catch (e) { /* shown in the banner */ }
  state.inflight = false;
  if (state.pending) { const [q, t] = state.pending; state.pending = null; moveTo(q, t); }
}

async function resetTo(k) {
  stopPlay();
  await apply(await api.reset(k));
  state.trail = [state.point];
  updateWalkJson();
}

// -- shape to shape --------------------------------------------------------------------------
async function deformTo(target) {
  stopPlay();
  state.frames = []; state.normals = [];
  // the frames come over the socket as soon as they are computed; their normals are computed
  // up front, so playback only uploads two arrays a frame
  const { meta, frames } = await api.deform(state.source, target);
  state.target = meta.target;
  map.draw();
  state.normals = View3D.normals(frames, await api.faces(state.source));
  state.frames = frames;
  $("scrub").max = meta.frames - 1; $("scrub").disabled = false; $("play").disabled = false;
  play();
}

function showFrame(i) {
  $("scrub").value = i;
  if (!view.showFrame(state.frames[i], state.normals[i], state.source)) {
    show(state.frames[i], state.source).catch(() => { /* shown in the banner */ });
  }
}

function stopPlay() { state.playing = false; $("play").textContent = "play"; }

function play() {
  if (!state.frames.length) return;
  state.playing = true; $("play").textContent = "pause";
  // frame index from the clock at PLAY_FPS (a late tick catches up, never drifts), started by
  // the first tick (its timestamp, the frame's start, may precede this call), half a 60 Hz tick
  // early so that frame boundaries fall between ticks, not on them
  const n = state.frames.length;
  let start = null, shownIdx = -1, shown = 0, first = null, last = null;
  const tick = (now) => {
    if (!state.playing) return;
    if (start === null) start = now - 1000 / 120;
    const i = Math.min(Math.floor(((now - start) * PLAY_FPS) / 1000), n - 1);
    if (i !== shownIdx) {
      showFrame(i); shownIdx = i; shown += 1;
      if (first === null) first = now;
      last = now;
    }
    if (i < n - 1) requestAnimationFrame(tick);
    else {
      metrics.playFps = last > first ? (shown - 1) / ((last - first) / 1000) : null;
      metrics.playFrames = shown;
      stopPlay();
    }
  };
  requestAnimationFrame(tick);
}

/** Landmark k becomes the source and the point goes to it (a click on its dot, the search). */
function pickLandmark(k) {
  state.source = k; state.target = null;
  if (state.located) { state.located = null; view.setCompare(null, null); } // back to the space's own
  return resetTo(k);
}

function onClick(k, p) {
  if (state.source === null || (k !== null && state.target !== null)) {
    if (k === null) return;
    pickLandmark(k).catch(() => { /* shown in the banner */ });
  } else {
    deformTo(k !== null ? k : p).catch(() => { /* shown in the banner */ });
  }
}

// -- a mesh of the user's: where it sits ------------------------------------------------------
async function locateFile(file) {
  stopPlay();
  $("status").textContent = `locating ${file.name}…`;
  const r = await api.locate(file.name, file);
  const loc = r.location;
  state.located = { name: r.name, point: loc.point, landmark: loc.landmark, ratio: loc.ratio, inside: loc.inside };
  await resetTo(loc.landmark);
  state.trail = [state.point];
  await apply(await api.move(loc.point)); // the space's mesh where the file's sits
  state.trail.push(state.point);
  updateWalkJson();
  view.setCompare(Float32Array.from(r.mesh.vertices), Uint32Array.from(r.mesh.faces));
  $("label").textContent += ` · ${r.name}`;
  $("status").textContent = `${r.name}: in the cell of ${state.space.names[loc.landmark]}, fit ` +
    `${loc.ratio.toFixed(2)} × the landmarks' own` + (loc.inside ? "" : " — far from this space");
}

// -- finding a landmark by name ---------------------------------------------------------------
const SEARCH_SHOWN = 10; // names offered at once (a hundred landmarks match "chair")

/** The landmarks whose names hold q (any case): the name itself first, then those starting
 * with it, then the rest, each in index order. */
function matches(q) {
  const s = q.trim().toLowerCase();
  if (!s) return [];
  const rank = (n) => (n === s ? 0 : n.startsWith(s) ? 1 : n.includes(s) ? 2 : -1);
  const hits = state.space.names.map((n, k) => [rank(n.toLowerCase()), k]).filter(([r]) => r >= 0);
  return hits.sort((a, b) => a[0] - b[0] || a[1] - b[1]).map(([, k]) => k);
}

function wireSearch() {
  const box = $("search"), list = $("searchList");
  let hits = [], active = 0;
  const close = () => { list.classList.add("hidden"); box.setAttribute("aria-expanded", "false"); };
  const render = () => {
    list.replaceChildren(...hits.slice(0, SEARCH_SHOWN).map((k, i) => {
      const li = document.createElement("li");
      li.textContent = state.space.names[k]; li.dataset.landmark = k; li.setAttribute("role", "option");
      if (i === active) { li.classList.add("active"); li.setAttribute("aria-selected", "true"); }
      // mousedown, not click: it comes before the box's blur closes the list
      li.addEventListener("mousedown", (e) => { e.preventDefault(); pick(k); });
      return li;
    }));
    if (hits.length > SEARCH_SHOWN) {
      const more = document.createElement("li");
      more.className = "more"; more.textContent = `… ${hits.length - SEARCH_SHOWN} more: type more of the name`;
      list.appendChild(more);
    }
    if (!hits.length && box.value.trim()) {
      const none = document.createElement("li");
      none.className = "more"; none.textContent = "no landmark by that name";
      list.appendChild(none);
    }
    const open = list.children.length > 0;
    list.classList.toggle("hidden", !open); box.setAttribute("aria-expanded", String(open));
  };
  const pick = (k) => {
    box.value = state.space.names[k];
    close();
    stopPlay();
    map.reveal(state.space.positions[k]); // panned into view when zoomed in elsewhere
    pickLandmark(k).catch(() => { /* shown in the banner */ });
  };
  box.addEventListener("input", () => { hits = matches(box.value); active = 0; render(); });
  box.addEventListener("focus", () => { if (box.value.trim()) { hits = matches(box.value); render(); } });
  box.addEventListener("blur", close);
  box.addEventListener("keydown", (e) => {
    const n = Math.min(hits.length, SEARCH_SHOWN);
    if (e.key === "ArrowDown" || e.key === "ArrowUp") {
      if (!n) return;
      e.preventDefault();
      active = (active + (e.key === "ArrowDown" ? 1 : n - 1)) % n;
      render();
    } else if (e.key === "Enter") {
      e.preventDefault();
      if (n) pick(hits[active]);
    } else if (e.key === "Escape") close();
  });
}

// -- walk files and exports ------------------------------------------------------------------
function walkJson() {
  return JSON.stringify({ format: "shapespace-walk", points: state.trail, steps: state.space.steps });
}
function updateWalkJson() { $("walkJson").value = walkJson(); }

function wireControls() {
  $("heat").addEventListener("change", () => map.setHeat($("heat").checked));
  $("fit").addEventListener("click", () => map.fit());
  $("resetBtn").addEventListener("click", () => resetTo(Number($("resetSel").value)).catch(() => {}));
  $("scrub").addEventListener("input", () => { stopPlay(); showFrame(Number($("scrub").value)); });
  $("play").addEventListener("click", () => (state.playing ? stopPlay() : play()));
  $("cloud").addEventListener("change", () => {
    view.cloudVisible = $("cloud").checked;
    updateCloud().catch(() => {});
  });
  $("detail").addEventListener("change", async () => {
    stopPlay();
    const box = $("detail");
    box.disabled = true;
    try {
      const meta = await apply(await api.detail(box.checked));
      state.detail = meta.preserve_detail;
    } catch (e) { box.checked = state.detail; /* shown in the banner */ }
    box.disabled = false;
  });
  $("blend").addEventListener("change", async () => {
    stopPlay();
    const box = $("blend");
    box.disabled = true;
    try {
      const meta = await apply(await api.blend(Number(box.value)));
      state.blend = meta.blend;
    } catch (e) { box.value = state.blend; /* shown in the banner */ }
    box.disabled = false;
  });
  $("locateFile").addEventListener("change", () => {
    const f = $("locateFile").files[0];
    if (f) locateFile(f).catch(() => { /* shown in the banner */ }).finally(() => { $("locateFile").value = ""; });
  });
  $("map").addEventListener("dragover", (e) => e.preventDefault());
  $("map").addEventListener("drop", (e) => {
    e.preventDefault();
    const f = e.dataTransfer.files[0];
    if (f) locateFile(f).catch(() => { /* shown in the banner */ });
  });
  $("expObj").addEventListener("click", () => { location.href = api.meshUrl(state.session, "obj"); });
  $("expGlb").addEventListener("click", () => { location.href = api.meshUrl(state.session, "glb"); });
  $("copyWalk").addEventListener("click", async () => {
    updateWalkJson();
    try { await navigator.clipboard.writeText(walkJson()); $("status").textContent = "walk JSON copied"; }
    catch (e) { $("walkJson").select(); }
  });
  $("expWalk").addEventListener("click", async () => {
    if (state.trail.length < 2) { showError("Walk first: drag the black point."); return; }
    let zip;
    try { zip = await api.walkZip(state.trail, state.space.steps, state.blend); } catch (e) { return; } // shown in the banner
    const a = document.createElement("a");
    a.href = URL.createObjectURL(zip); a.download = "walk.zip"; a.click();
  });
  $("expVideo").addEventListener("click", async () => {
    if (state.trail.length < 2) { showError("Walk first: drag the black point."); return; }
    const btn = $("expVideo");
    btn.disabled = true;
    $("status").textContent = "rendering the walk video…";
    let video;
    try { video = await api.walkVideo(state.trail, state.space.steps, state.blend); } catch (e) { return; } // shown in the banner
    finally { btn.disabled = false; }
    $("status").textContent = "walk video rendered";
    const a = document.createElement("a");
    a.href = URL.createObjectURL(video); a.download = "walk.mp4"; a.click();
  });
}

// -- start -----------------------------------------------------------------------------------
async function start() {
  const sp = await api.space();
  state.space = sp;
  state.blend = sp.blend; // the server's default, until the session's first state
  $("title").textContent = `${sp.names.length} landmarks · ${sp.generator}`;
  sp.names.forEach((n, k) => {
    const o = document.createElement("option"); o.value = k; o.textContent = n; $("resetSel").appendChild(o);
  });
  if (!sp.heat.phi) $("heat").disabled = true;
  const first = await api.openSession(0); // this tab's session again after a reload
  state.session = first.meta.session;
  state.detail = Boolean(first.meta.preserve_detail);
  $("detail").checked = state.detail; // not a reload's remembered box: the session's own flow
  state.blend = first.meta.blend; // a resumed session keeps its own
  $("blend").value = state.blend;
  map = new SpaceMap($("map"), $("thumb"), sp, {
    marks: () => state,
    onWalk: (p, t0) => { stopPlay(); moveTo(p, t0); },
    onClick,
    thumbUrl: api.thumbUrl,
    onDraw: () => { metrics.mapDraws += 1; },
  });
  wireControls();
  wireSearch();
  map.fit();
  await apply(first);
  state.trail = [state.point];
  updateWalkJson();
  // the session lives with the socket: a closed tab frees it, a server gone is noticed at once
}
if (!api.token) showError(api.NO_TOKEN);
else start().catch((e) => showError(`Could not start: ${e.message}`));
