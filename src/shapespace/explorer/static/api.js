// The server's API (see web.py): the session's socket, HTTP requests, errors, and the binary
// vertex payloads.
//
// The session lives on one WebSocket (moves, resets, settings, deformations and their frames);
// files, thumbnails and exports are HTTP requests. A failed request is reported to the status
// listener (main.js shows it in the banner) and rejects; a successful one reports "ok" (the
// banner goes); a closed socket reports the server unreachable at once (no polling).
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

let listener = { error: () => {}, ok: () => {}, progress: () => {} };

/** Set who hears about failed ({error(message)}) and successful ({ok()}) requests, and the
 * progress of long work ({progress(op, done, total)}). */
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

/** Binary messages: uint32 n (little endian) | n bytes of JSON | padding to 4 | float32 vertices. */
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

/** A request the server dropped because a newer one made it pointless (not an error). */
export class Cancelled extends Error {}

const SESSION_KEY = "shapespace-session";

/** The session's socket: ``send(op, args)`` resolves with the answer to that op (a parsed
 * payload, or for a deformation {meta, frames}); ``session`` is its id once open. */
class Socket {
  constructor() { this.seq = 0; this.waiting = new Map(); this.ws = null; this.session = null; }

  /** Open the socket (resuming this tab's session after a reload); resolves with its first state. */
  open(landmark) {
    let resume = "";
    try { resume = sessionStorage.getItem(SESSION_KEY) || ""; } catch (e) { /* storage disabled */ }
    const q = new URLSearchParams({ token, landmark: String(landmark) });
    if (resume) q.set("session", resume);
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/ws?${q}`);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    const first = new Promise((resolve, reject) => this.waiting.set(0, { resolve, reject, frames: null }));
    ws.onmessage = (e) => this.receive(e.data);
    ws.onclose = () => {
      listener.error(UNREACHABLE);
      for (const w of this.waiting.values()) w.reject(new Error(UNREACHABLE));
      this.waiting.clear();
    };
    return first.then((p) => {
      this.session = p.meta.session;
      try { sessionStorage.setItem(SESSION_KEY, this.session); } catch (e) { /* storage disabled */ }
      return p;
    });
  }

  send(op, args = {}) {
    const seq = ++this.seq;
    const p = new Promise((resolve, reject) => this.waiting.set(seq, { resolve, reject, frames: null }));
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) {
      this.waiting.delete(seq);
      listener.error(UNREACHABLE);
      return Promise.reject(new Error(UNREACHABLE));
    }
    this.ws.send(JSON.stringify({ op, seq, ...args }));
    return p;
  }

  receive(data) {
    if (typeof data !== "string") {
      const p = parsePayload(data);
      const w = this.waiting.get(p.meta.seq);
      if (!w) return;
      if (p.meta.type === "frame") {
        w.frames[p.meta.i] = p.vertices;
        if (++w.got === w.frames.length) { this.waiting.delete(p.meta.seq); listener.ok(); w.resolve({ meta: w.meta, frames: w.frames }); }
        return;
      }
      this.waiting.delete(p.meta.seq);
      listener.ok();
      w.resolve(p);
      return;
    }
    const m = JSON.parse(data);
    const w = this.waiting.get(m.seq);
    if (m.type === "progress") { listener.progress(m.op, m.done, m.total); return; }
    if (m.type === "deform" && w) { w.meta = m; w.frames = new Array(m.frames); w.got = 0; return; }
    if (m.type === "error") listener.error(`Request failed: ${m.error}`);
    if (!w) return;
    this.waiting.delete(m.seq);
    w.reject(m.type === "cancelled" ? new Cancelled(m.reason || "cancelled") : new Error(m.error));
  }
}

const sock = new Socket();

const faceCache = new Map();

/** The space: names, colors, positions, edges, hull, FEM, heat, and the server's defaults the
 * page uses (steps: a walk's, blend, frames) (GET /api/space). */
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

/** Open this tab's session (at a landmark): {meta: {session, landmark, point, ...}, vertices}. */
export function openSession(landmark) { return sock.open(landmark); }
export const session = () => sock.session;
export function reset(landmark) { return sock.send("reset", { landmark }); }
/** Move the session's point to p = [x, y]: meta has landmark, point, server_ms. */
export function move(p) { return sock.send("move", { x: p[0], y: p[1] }); }
/** Switch the session's detail-preserving flow on or off: the current mesh, recomputed. */
export function detail(on) { return sock.send("detail", { on }); }
/** Set the half-width of the session's cross-fade band at Voronoi boundaries (0: off). */
export function blend(width) { return sock.send("blend", { width }); }
/** The deformation of landmark source towards target (a landmark or [x, y]): {meta, frames},
 * the frames sent over the socket as soon as they are computed. */
export function deform(source, target) { return sock.send("deform", { source, target }); }
export async function cloud(p) { return (await sock.send("cloud", { x: p[0], y: p[1] })).vertices; }
/** Stop this session's long work (a deformation computing, an export). */
export function cancel() { if (sock.ws && sock.ws.readyState === WebSocket.OPEN) sock.ws.send(JSON.stringify({ op: "cancel" })); }
/** A Blob: the zip of the walk's OBJ frames and its walk.json. */
export async function walkZip(points, steps, blend) {
  return (await request("/api/export/walk", { points, steps, blend, session: sock.session })).blob();
}
/** A Blob: the walk's video (MP4), every frame rendered by the server. */
export async function walkVideo(points, steps, blend) {
  return (await request("/api/export/video", { points, steps, blend, session: sock.session })).blob();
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
