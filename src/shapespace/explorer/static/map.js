// The 2D map of the space (a canvas): Voronoi cells in the landmark colors the server sends
// (the report's palette) or the energy heat map per FEM element, Delaunay edges, landmark
// names, hover thumbnails, the walk's trail and the marks; pan (drag) and zoom (wheel).
//
// The map owns its view; what it marks (the point, trail, source and target) it reads from
// marks() at every draw. Pointer gestures become calls to the handlers: onWalk(p, t0) while
// the current point is dragged, onClick(landmark or null, p) for a click.

import { metrics } from "./metrics.js";

function hexRgb(c) {
  const n = parseInt(c.slice(1), 16);
  return [(n >> 16) & 255, (n >> 8) & 255, n & 255];
}

function heatColor(u) { // viridis-like, u in [0, 1]
  const s = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const t = Math.min(Math.max(u, 0), 1) * 4, i = Math.min(Math.floor(t), 3), w = t - i;
  return `rgb(${s[i].map((c, k) => Math.round(c * (1 - w) + s[i + 1][k] * w)).join(",")})`;
}

export class SpaceMap {
  constructor(canvas, thumb, space, { marks, onWalk, onClick, thumbUrl }) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.thumb = thumb;
    this.space = space;
    this.marks = marks;
    this.onWalk = onWalk;
    this.onClick = onClick;
    this.thumbUrl = thumbUrl;
    this.rgb = space.colors.map(hexRgb);
    this.hull = space.hull.map((i) => space.positions[i]);
    this.heat = false;
    this.view = { scale: 1, cx: 0, cy: 0 };
    this.cells = null; // the cells (or heat) layer, redrawn when the view or the mode changes
    this.cellsKey = "";
    this.drag = null;
    this.listen();
  }

  // -- coordinates ------------------------------------------------------------------------------
  toScreen(p) {
    const v = this.view, c = this.canvas;
    return [c.width / 2 + (p[0] - v.cx) * v.scale, c.height / 2 - (p[1] - v.cy) * v.scale];
  }

  toSpace(x, y) {
    const v = this.view, c = this.canvas;
    return [(x - c.width / 2) / v.scale + v.cx, -(y - c.height / 2) / v.scale + v.cy];
  }

  /** The landmark within 10 pixels of the canvas point (sx, sy), or null. */
  landmarkAt(sx, sy) {
    let best = null, bd = 10 * 10;
    this.space.positions.forEach((p, k) => {
      const [x, y] = this.toScreen(p);
      const d = (x - sx) ** 2 + (y - sy) ** 2;
      if (d < bd) { bd = d; best = k; }
    });
    return best;
  }

  fit() {
    const P = this.space.positions, c = this.canvas;
    const xs = P.map((p) => p[0]), ys = P.map((p) => p[1]);
    const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
    this.view = { scale: (c.width - 70) / Math.max(x1 - x0, y1 - y0), cx: (x0 + x1) / 2, cy: (y0 + y1) / 2 };
    this.draw();
  }

  setHeat(on) { this.heat = on && !!this.space.heat.phi; this.draw(); }

  // -- drawing ----------------------------------------------------------------------------------
  insideHull(p) {
    const H = this.hull;
    for (let i = 0; i < H.length; i++) {
      const a = H[i], b = H[(i + 1) % H.length];
      if ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) < -1e-12) return false;
    }
    return true;
  }

  buildCells() {
    const key = JSON.stringify(this.view) + this.heat;
    if (this.cells && key === this.cellsKey) return;
    this.cellsKey = key;
    const { width, height } = this.canvas;
    this.cells = document.createElement("canvas");
    this.cells.width = width; this.cells.height = height;
    const c = this.cells.getContext("2d");
    const sp = this.space;
    if (this.heat) {
      const heat = sp.heat.phi, lo = Math.min(...heat), hi = Math.max(...heat);
      sp.fem.elements.forEach((e, f) => {
        c.fillStyle = c.strokeStyle = heatColor((heat[f] - lo) / (hi - lo || 1));
        c.beginPath();
        e.forEach((n, k) => { const [x, y] = this.toScreen(sp.fem.nodes[n]); k ? c.lineTo(x, y) : c.moveTo(x, y); });
        c.closePath(); c.fill(); c.stroke();
      });
      return;
    }
    const img = c.createImageData(width, height);
    const P = sp.positions;
    for (let y = 0; y < height; y++) {
      for (let x = 0; x < width; x++) {
        const p = this.toSpace(x + 0.5, y + 0.5);
        if (!this.insideHull(p)) continue;
        let best = 0, bd = Infinity;
        for (let k = 0; k < P.length; k++) {
          const d = (P[k][0] - p[0]) ** 2 + (P[k][1] - p[1]) ** 2;
          if (d < bd) { bd = d; best = k; }
        }
        const o = 4 * (y * width + x), rgb = this.rgb[best];
        img.data[o] = rgb[0]; img.data[o + 1] = rgb[1]; img.data[o + 2] = rgb[2]; img.data[o + 3] = 255;
      }
    }
    c.putImageData(img, 0, 0);
  }

  dot(p, r, fill, stroke) {
    const ctx = this.ctx, [x, y] = this.toScreen(p);
    ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.fillStyle = fill; ctx.fill();
    if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke(); }
  }

  draw() {
    const sp = this.space, ctx = this.ctx, { width, height } = this.canvas;
    const m = this.marks();
    this.buildCells();
    ctx.clearRect(0, 0, width, height);
    ctx.drawImage(this.cells, 0, 0);
    ctx.strokeStyle = "#666"; ctx.lineWidth = 1;
    for (const [i, j] of sp.edges) {
      const a = this.toScreen(sp.positions[i]), b = this.toScreen(sp.positions[j]);
      ctx.beginPath(); ctx.moveTo(...a); ctx.lineTo(...b); ctx.stroke();
    }
    if (m.trail.length > 1) {
      ctx.strokeStyle = "rgba(20,20,20,0.7)"; ctx.lineWidth = 2; ctx.beginPath();
      m.trail.forEach((p, k) => { const [x, y] = this.toScreen(p); k ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
      ctx.stroke();
    }
    ctx.font = "11px system-ui";
    sp.positions.forEach((p, k) => {
      this.dot(p, 4, "#222");
      const [x, y] = this.toScreen(p);
      const w = ctx.measureText(sp.names[k]).width; // names stay inside the canvas
      ctx.fillStyle = "#111"; ctx.fillText(sp.names[k], x + 6 + w < width - 2 ? x + 6 : x - 6 - w, y - 6);
    });
    if (m.source !== null) this.dot(sp.positions[m.source], 7, "#2c5be6", "#000");
    if (m.target !== null) this.dot(m.target, 7, "#e02a2a", "#000");
    if (m.located) this.dot(m.located.point, 11, "#f29a1d", "#000"); // where a dropped mesh sits (a ring round the point)
    this.dot(m.point, 6, "#fff", "#000");
    this.dot(m.point, 3, "#000");
    metrics.mapDraws += 1;
  }

  // -- gestures ---------------------------------------------------------------------------------
  listen() {
    const c = this.canvas;
    c.addEventListener("pointerdown", (ev) => {
      const [px, py] = this.toScreen(this.marks().point);
      const onPoint = (px - ev.offsetX) ** 2 + (py - ev.offsetY) ** 2 < 12 * 12;
      this.drag = { x: ev.offsetX, y: ev.offsetY, moved: false, mode: onPoint ? "walk" : "pan", view: { ...this.view } };
      this.thumb.classList.add("hidden");
      c.setPointerCapture(ev.pointerId);
    });
    c.addEventListener("pointermove", (ev) => {
      const t0 = performance.now();
      const d = this.drag;
      if (!d) { this.hover(ev.offsetX, ev.offsetY); return; }
      if (Math.abs(ev.offsetX - d.x) + Math.abs(ev.offsetY - d.y) > 3) d.moved = true;
      if (!d.moved) return;
      if (d.mode === "walk") {
        this.onWalk(this.toSpace(ev.offsetX, ev.offsetY), t0);
      } else {
        this.view.cx = d.view.cx - (ev.offsetX - d.x) / this.view.scale;
        this.view.cy = d.view.cy + (ev.offsetY - d.y) / this.view.scale;
        this.draw();
      }
    });
    c.addEventListener("pointerup", (ev) => {
      const d = this.drag;
      this.drag = null;
      if (!d || d.moved) return;
      this.onClick(this.landmarkAt(ev.offsetX, ev.offsetY), this.toSpace(ev.offsetX, ev.offsetY));
    });
    c.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      const before = this.toSpace(ev.offsetX, ev.offsetY);
      this.view.scale *= Math.exp(-ev.deltaY * 0.001);
      const after = this.toSpace(ev.offsetX, ev.offsetY);
      this.view.cx += before[0] - after[0]; this.view.cy += before[1] - after[1];
      this.draw();
    }, { passive: false });
  }

  hover(x, y) { // a landmark's thumbnail beside the pointer
    const k = this.landmarkAt(x, y), th = this.thumb;
    if (k === null) { th.classList.add("hidden"); return; }
    th.src = this.thumbUrl(k);
    th.style.left = `${x + 20}px`; th.style.top = `${y + 10}px`;
    th.classList.remove("hidden");
  }
}
