// The server's API (see api.py): requests, errors, and the binary vertex payloads.
//
// A failed request is reported to the status listener (main.js shows it in the banner) and
// rejects; a successful one reports "ok" (the banner goes).
//
// Every API request carries the launch's token, read from this page's address (the one
// `shapespace explore` prints, ending in ?token=...): as a header on fetches, as a query
// parameter where the browser makes the request itself (thumbnails, downloads).

export const UNREACHABLE = "The shapespace server is not reachable (stopped?). Restart `shapespace explore` and reload.";
export const NO_TOKEN = "This page needs the address `shapespace explore` printed, with its ?token=... " +
  "(the server refuses requests without it).";

const TOKEN_KEY = "shapespace-token";
/** The launch's token: from the address, else from this tab's earlier visit ("" if none). */
export const token = (() => {
  const t = new URLSearchParams(location.search).get("token");
  try {
    if (t) sessionStorage.setItem(TOKEN_KEY, t);
    return t || sessionStorage.getItem(TOKEN_KEY) || "";
  } catch (e) { return t || ""; } // storage disabled
})();
const withToken = (path) => `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}`;
const HEADERS = { "X-Shapespace-Token": token };

let listener = { error: () => {}, ok: () => {} };

/** Set who hears about failed ({error(message)}) and successful ({ok()}) requests. */
export function onStatus(l) { listener = l; }

async function request(path, body) {
  let r;
  try {
    r = await fetch(path, body === undefined ? { headers: HEADERS } : {
      method: "POST", headers: { ...HEADERS, "Content-Type": "application/json" }, body: JSON.stringify(body),
    });
  } catch (e) {
    listener.error(UNREACHABLE);
    throw e;
  }
  if (!r.ok) {
    let msg = `${r.status} ${r.statusText}`;
    try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
    listener.error(`Request failed: ${msg}`);
    throw new Error(msg);
  }
  listener.ok();
  return r;
}

/** Binary replies: uint32 n (little endian) | n bytes of JSON | padding to 4 | float32 vertices. */
export function parsePayload(buf) {
  const n = new DataView(buf).getUint32(0, true);
  const meta = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const off = 4 + n + ((4 - ((4 + n) % 4)) % 4);
  const all = new Float32Array(buf, off);
  if (!meta.ghost) return { meta, vertices: all };
  // the shown mesh's vertices, then the ghost's
  const k = 3 * (meta.n_vertices ?? all.length / 3);
  return { meta, vertices: all.subarray(0, k), ghost: all.subarray(k) };
}

async function payload(path, body) {
  return parsePayload(await (await request(path, body)).arrayBuffer());
}

const faceCache = new Map();

/** The space: names, colors, positions, edges, hull, FEM, heat (GET /api/space). */
export async function space() { return (await request("/api/space")).json(); }

/** Uint32Array (F * 3) faces of landmark k's mesh (fetched once). */
export function faces(k) {
  if (!faceCache.has(k)) {
    const p = request(`/api/faces/${k}`).then(async (r) => new Uint32Array(await r.arrayBuffer()));
    p.catch(() => faceCache.delete(k)); // a failed fetch is retried next time
    faceCache.set(k, p);
  }
  return faceCache.get(k);
}

/** A new session at a landmark: {meta: {session, landmark, point, ...}, vertices}. */
export function newSession(landmark) { return payload("/api/session", { landmark }); }
export function reset(session, landmark) { return payload("/api/reset", { session, landmark }); }
/** Move the session's point to p = [x, y]: meta has landmark, point, server_ms. */
export function move(session, p) { return payload("/api/move", { session, x: p[0], y: p[1] }); }
/** Switch the session's detail-preserving flow on or off: the current mesh, recomputed. */
export function detail(session, on) { return payload("/api/detail", { session, on }); }
/** Set the half-width of the session's cross-fade band at Voronoi boundaries (0: off). */
export function blend(session, width) { return payload("/api/blend", { session, width }); }
/** Precompute the deformation of landmark source towards target (a landmark or [x, y]). */
export async function deform(session, source, target) {
  return (await request("/api/deform", { session, source, target })).json();
}
export async function frame(session, i) { return (await payload(`/api/frame?session=${session}&i=${i}`)).vertices; }
export async function cloud(p) { return (await payload(`/api/cloud?x=${p[0]}&y=${p[1]}`)).vertices; }
/** A Blob: the zip of the walk's OBJ frames and its walk.json. */
export async function walkZip(points, steps, blend = 0) {
  return (await request("/api/export/walk", { points, steps, blend })).blob();
}
/** A Blob: the walk's video (MP4), every frame rendered by the server. */
export async function walkVideo(points, steps, blend = 0) {
  return (await request("/api/export/video", { points, steps, blend })).blob();
}
/** Where a mesh file (a File or Blob named name) sits in the space: {location, name, mesh}. */
export async function locate(name, file) {
  const bytes = new Uint8Array(await file.arrayBuffer());
  let bin = "";
  for (let i = 0; i < bytes.length; i += 0x8000) bin += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return (await request("/api/locate", { name, data: btoa(bin) })).json();
}
export const meshUrl = (session, format) => withToken(`/api/export/mesh?session=${session}&format=${format}`);
export const thumbUrl = (k) => withToken(`/api/thumb/${k}.png`);

/** Whether the server answers OK (and keeps the session alive); rejects when it is unreachable
 * (no banner: the caller decides). */
export async function health(session) {
  const q = session ? `?session=${encodeURIComponent(session)}` : "";
  return (await fetch(`/api/health${q}`, { headers: HEADERS })).ok;
}

/** Let the server drop the session now (the tab goes away): survives the page's unloading. */
export function close(session) {
  fetch("/api/close", {
    method: "POST", keepalive: true, headers: { ...HEADERS, "Content-Type": "application/json" },
    body: JSON.stringify({ session }),
  }).catch(() => { /* the server is gone too */ });
}
