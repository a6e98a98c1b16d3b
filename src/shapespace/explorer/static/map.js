// The 2D map of the space (a canvas): Voronoi cells in the landmark colors the server sends
// (the report's palette) or the energy heat map per FEM element, Delaunay edges, landmark
// names, hover thumbnails, the walk's trail and the marks; pan (drag) and zoom (wheel).
// Names that would overlap are thinned by zoom level (labelLayout): every dot draws, and a
// name only where it covers no other name nor dot; zooming in makes room for more.
// One module for two pages: the explorer's, and the static page of a baked space
// (portable/web.py copies this file into the site; it imports nothing).
//
// The map owns its view; what it marks (the point, trail, source and target) it reads from
// marks() at every draw. Pointer gestures become calls to the handlers: onWalk(p, t0) while
// the current point is dragged, onClick(landmark or null, p) for a click.

/** [r, g, b] (0-255) of a color given as "#rrggbb" or as [r, g, b] already. */
function rgbOf(c) {
  if (typeof c !== "string") return c;
  const n = parseInt(c.slice(1), 16);
  return [(n >> 16) & 255, (n >> 8) & 255, n & 255];
}

function heatColor(u) { // viridis-like, u in [0, 1]
  const s = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const t = Math.min(Math.max(u, 0), 1) * 4, i = Math.min(Math.floor(t), 3), w = t - i;
  return `rgb(${s[i].map((c, k) => Math.round(c * (1 - w) + s[i + 1][k] * w)).join(",")})`;
}

/** The part of the convex polygon poly (points [x, y]) where n . p <= c0. */
function clipHalfPlane(poly, n, c0) {
  const out = [];
  poly.forEach((a, i) => {
    const b = poly[(i + 1) % poly.length];
    const da = n[0] * a[0] + n[1] * a[1] - c0, db = n[0] * b[0] + n[1] * b[1] - c0;
    if (da <= 0) out.push(a);
    if ((da < 0 && db > 0) || (da > 0 && db < 0)) {
      const t = da / (da - db);
      out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
    }
  });
  return out;
}

/** Twice the signed area of the polygon poly (points [x, y]); positive counter-clockwise. */
function area2(poly) {
  let a = 0;
  poly.forEach((p, i) => { const q = poly[(i + 1) % poly.length]; a += p[0] * q[1] - q[0] * p[1]; });
  return a;
}

const FONT = "11px system-ui";
const GAP = 2; // pixels kept free between a name and another name or dot
const DOT = 4; // a landmark dot's radius
const FIT_MARGIN = 35; // canvas pixels around the map in the fitted view (room for the names)

export class SpaceMap {
  /** space: positions, names, edges, hull (indices into positions, or points [x, y]), and,
   * unless `colors` is given, colors; for the heat map, heat.phi and fem.
   * marks() -> {point, trail, source, target, located?}: source a landmark or null, target a
   * landmark or a point or null, located {point} or null (absent: none).
   * Options: thumbUrl(k) the URL of landmark k's thumbnail; colors (default space.colors) each
   * landmark's color, "#rrggbb" or [r, g, b]; segment (default false) draws the shape to
   * shape's segment from the source to the target; onDraw() after every draw (the map counts
   * its draws in `draws` too, and keeps the names it drew in `labels`). */
  constructor(canvas, thumb, space, { marks, onWalk, onClick, thumbUrl, colors = space.colors, segment = false,
                                      onDraw = null }) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.thumb = thumb;
    this.space = space;
    this.marks = marks;
    this.onWalk = onWalk;
    this.onClick = onClick;
    this.thumbUrl = thumbUrl;
    this.segment = segment;
    this.onDraw = onDraw;
    this.rgb = colors.map(rgbOf);
    this.hull = space.hull.map((h) => (typeof h === "number" ? space.positions[h] : h));
    // each landmark's Voronoi cell within the hull, as a polygon in space coordinates: the hull
    // clipped by the bisectors with every other landmark (exact, and independent of the view)
    const P = space.positions;
    this.polys = P.map((a, k) => {
      let cell = this.hull;
      for (let j = 0; j < P.length && cell.length; j++) {
        const b = P[j];
        if (j !== k) cell = clipHalfPlane(cell, [b[0] - a[0], b[1] - a[1]], (b[0] ** 2 + b[1] ** 2 - a[0] ** 2 - a[1] ** 2) / 2);
      }
      return cell;
    });
    // which name wins where names would overlap: the largest cells first (the landmarks whose
    // mesh covers most of the map), ties by index. A fixed order, so a pan never changes which
    // names show and a zoom only adds or removes some
    const areas = this.polys.map((c) => (c.length >= 3 ? Math.abs(area2(c)) : 0));
    this.priority = P.map((_, k) => k).sort((a, b) => areas[b] - areas[a] || a - b);
    const B = this.hull.length ? this.hull : P, xs = B.map((p) => p[0]), ys = B.map((p) => p[1]);
    this.extent = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)]; // what fit() shows
    this.midX = (this.extent[0] + this.extent[1]) / 2; // names lean towards the middle
    this.ctx.font = FONT;
    this.textBox = space.names.map((n) => {
      const m = this.ctx.measureText(n);
      // the font's ascent and descent (the same for every name), else 11 px text's usual ones
      return { w: m.width, asc: m.fontBoundingBoxAscent || 10, desc: m.fontBoundingBoxDescent || 3 };
    });
    this.layout = null; // the names' places for the current scale and marks (labelLayout)
    this.layoutKey = "";
    this.labels = []; // the names drawn by the last draw, their boxes in canvas pixels
    this.heat = false;
    this.view = { scale: 1, cx: 0, cy: 0 };
    this.cells = null; // the cells (or heat) layer, redrawn when the view or the mode changes
    this.cellsKey = "";
    this.drag = null;
    this.draws = 0;
    this.resize();
    this.listen();
  }

  /** Match the canvas's pixels to its displayed size (CSS pixels, set by the page's layout),
   * keeping the part of the space it shows; true when the size changed (then draw). */
  resize() {
    const c = this.canvas;
    const w = Math.max(1, c.clientWidth), h = Math.max(1, c.clientHeight);
    if (w === c.width && h === c.height) return false;
    this.view.scale *= Math.min(w, h) / Math.min(c.width, c.height);
    c.width = w; c.height = h;
    this.cells = null; // the cells layer has the canvas's size
    return true;
  }

  // -- coordinates ------------------------------------------------------------------------------
  // canvas pixels (the drawing's) from here on; pointer events come in CSS pixels: at(ev)

  /** The canvas point (canvas pixels) of a pointer or wheel event on the canvas. */
  at(ev) {
    const c = this.canvas;
    return [(ev.offsetX * c.width) / (c.clientWidth || c.width), (ev.offsetY * c.height) / (c.clientHeight || c.height)];
  }

  toScreen(p) {
    const v = this.view, c = this.canvas;
    return [c.width / 2 + (p[0] - v.cx) * v.scale, c.height / 2 - (p[1] - v.cy) * v.scale];
  }

  toSpace(x, y) {
    const v = this.view, c = this.canvas;
    return [(x - c.width / 2) / v.scale + v.cx, -(y - c.height / 2) / v.scale + v.cy];
  }

  /** Viewport (client) coordinates of the space point p (for tests' mouse events). */
  toClient(p) {
    const [x, y] = this.toScreen(p), r = this.canvas.getBoundingClientRect();
    return [r.left + (x * r.width) / this.canvas.width, r.top + (y * r.height) / this.canvas.height];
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

  /** The view that shows the hull (the landmarks' convex hull, or a baked space's outline) whole,
   * FIT_MARGIN pixels from the canvas's edges at least. */
  fit() {
    const c = this.canvas, [x0, x1, y0, y1] = this.extent;
    this.view = { scale: (Math.min(c.width, c.height) - 2 * FIT_MARGIN) / (Math.max(x1 - x0, y1 - y0) || 1),
                  cx: (x0 + x1) / 2, cy: (y0 + y1) / 2 };
    this.draw();
  }

  setHeat(on) { this.heat = on && !!this.space.heat.phi; this.draw(); }

  // -- drawing ----------------------------------------------------------------------------------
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
    // the cells' polygons (made once) drawn in the view: the cost does not grow with the canvas
    c.lineWidth = 1; c.lineJoin = "round";
    this.polys.forEach((cell, k) => {
      if (cell.length < 3) return;
      c.fillStyle = c.strokeStyle = `rgb(${this.rgb[k].join(",")})`;
      c.beginPath();
      cell.forEach((p, i) => { const [x, y] = this.toScreen(p); i ? c.lineTo(x, y) : c.moveTo(x, y); });
      c.closePath(); c.fill(); c.stroke(); // the stroke closes the seams the edges' antialiasing leaves
    });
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
    const target = typeof m.target === "number" ? sp.positions[m.target] : m.target;
    if (this.segment && m.source !== null && target !== null) { // the shape to shape's segment
      const a = this.toScreen(sp.positions[m.source]), b = this.toScreen(target);
      ctx.strokeStyle = "#2c5be6"; ctx.lineWidth = 3;
      ctx.beginPath(); ctx.moveTo(...a); ctx.lineTo(...b); ctx.stroke();
    }
    if (m.trail.length > 1) {
      ctx.strokeStyle = "rgba(20,20,20,0.7)"; ctx.lineWidth = 2; ctx.beginPath();
      m.trail.forEach((p, k) => { const [x, y] = this.toScreen(p); k ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
      ctx.stroke();
    }
    sp.positions.forEach((p) => this.dot(p, DOT, "#222")); // every landmark's dot, always
    ctx.font = FONT; ctx.fillStyle = "#111";
    this.labels = [];
    for (const { k, dx, dy } of this.labelLayout(m)) {
      const [x, y] = this.toScreen(sp.positions[k]), b = this.textBox[k];
      const left = x + dx, top = y + dy - b.asc, h = b.asc + b.desc;
      if (left > width || left + b.w < 0 || top > height || top + h < 0) continue; // off the canvas
      ctx.fillText(sp.names[k], left, y + dy);
      this.labels.push({ k, name: sp.names[k], left, top, width: b.w, height: h });
    }
    if (m.source !== null) this.dot(sp.positions[m.source], 7, "#2c5be6", "#000");
    if (target !== null) this.dot(target, 7, "#e02a2a", "#000");
    if (m.located) this.dot(m.located.point, 11, "#f29a1d", "#000"); // where a dropped mesh sits (a ring round the point)
    this.dot(m.point, 6, "#fff", "#000");
    this.dot(m.point, 3, "#000");
    this.draws += 1;
    if (this.onDraw) this.onDraw();
  }

  /** Where each name goes at the current scale: [{k, dx, dy}], the offset of its text's left
   * end and baseline from its landmark's point (canvas pixels). Greedy, in priority order
   * (the source and target first, then this.priority): each name takes the first of eight places
   * round its dot (on the side towards the middle of the map above, below and level with it; then
   * centred above and below; then on the other side) that covers no name placed before and no
   * landmark's dot, and stays within the
   * map's frame (its extent and FIT_MARGIN: the canvas, in the fitted view); none: not drawn.
   * All of it is relative to the points at this scale, so the layout is the same wherever the
   * view is panned (no flicker) and is made again only on a zoom, a resize or new marks. */
  labelLayout(m) {
    const source = typeof m.source === "number" ? m.source : null, target = typeof m.target === "number" ? m.target : null;
    const key = `${this.view.scale} ${source} ${target}`;
    if (this.layout && key === this.layoutKey) return this.layout;
    const s = this.view.scale, P = this.space.positions;
    const at = P.map((p) => [p[0] * s, -p[1] * s]); // the screen up to a translation
    // boxes [x0, y0, x1, y1], each grown by GAP: the dots first (a name never hides a landmark)
    const taken = at.map(([x, y]) => [x - DOT - GAP, y - DOT - GAP, x + DOT + GAP, y + DOT + GAP]);
    // (its own dot aside: each place keeps its name clear of its circle, though not of its box)
    const free = (b, k) => !taken.some((t, j) => j !== k && b[0] < t[2] && b[2] > t[0] && b[1] < t[3] && b[3] > t[1]);
    const order = [source, target, ...this.priority].filter((k, i, a) => k !== null && a.indexOf(k) === i);
    const [x0, x1, y0, y1] = this.extent, f = FIT_MARGIN - GAP;
    const frame = [x0 * s - f, -y1 * s - f, x1 * s + f, -y0 * s + f];
    const within = (b) => b[0] >= frame[0] && b[1] >= frame[1] && b[2] <= frame[2] && b[3] <= frame[3];
    this.layout = [];
    for (const k of order) {
      const { w, asc, desc } = this.textBox[k], [x, y] = at[k];
      const right = [DOT + 2, DOT + 2 + w], left = [-DOT - 2 - w, -DOT - 2];
      const above = -DOT - 2 - desc, below = DOT + 2 + asc, level = (asc - desc) / 2;
      const [inner, outer] = P[k][0] < this.midX ? [right, left] : [left, right], centred = [-w / 2, w / 2];
      const beside = ([a, b]) => [a + Math.sign(a), b + Math.sign(a)]; // level: a pixel further off the dot
      const spots = [[...inner, above], [...inner, below], [...beside(inner), level], [...centred, above],
                     [...centred, below], [...outer, above], [...outer, below], [...beside(outer), level]];
      for (const [dx0, dx1, dy] of spots) {
        const box = [x + dx0 - GAP, y + dy - asc - GAP, x + dx1 + GAP, y + dy + desc + GAP];
        if (!within(box) || !free(box, k)) continue;
        taken.push(box);
        this.layout.push({ k, dx: dx0, dy });
        break;
      }
    }
    this.layoutKey = key;
    return this.layout;
  }

  /** Pan (the scale kept) so that the space point p is in view, at least `margin` canvas pixels
   * inside the canvas; a point already there moves nothing. */
  reveal(p, margin = 40) {
    const [x, y] = this.toScreen(p), { width, height } = this.canvas;
    if (x >= margin && x <= width - margin && y >= margin && y <= height - margin) return;
    this.view.cx = p[0]; this.view.cy = p[1];
    this.draw();
  }

  // -- gestures ---------------------------------------------------------------------------------
  listen() {
    const c = this.canvas;
    c.addEventListener("pointerdown", (ev) => {
      const [x, y] = this.at(ev), [px, py] = this.toScreen(this.marks().point);
      const onPoint = (px - x) ** 2 + (py - y) ** 2 < 12 * 12;
      this.drag = { x, y, moved: false, mode: onPoint ? "walk" : "pan", view: { ...this.view } };
      this.thumb.classList.add("hidden");
      c.setPointerCapture(ev.pointerId);
    });
    c.addEventListener("pointermove", (ev) => {
      const t0 = performance.now();
      const d = this.drag, [x, y] = this.at(ev);
      if (!d) { this.hover(x, y, ev); return; }
      if (Math.abs(x - d.x) + Math.abs(y - d.y) > 3) d.moved = true;
      if (!d.moved) return;
      if (d.mode === "walk") {
        this.onWalk(this.toSpace(x, y), t0);
      } else {
        this.view.cx = d.view.cx - (x - d.x) / this.view.scale;
        this.view.cy = d.view.cy + (y - d.y) / this.view.scale;
        this.draw();
      }
    });
    c.addEventListener("pointerup", (ev) => {
      const d = this.drag, [x, y] = this.at(ev);
      this.drag = null;
      if (!d || d.moved) return;
      this.onClick(this.landmarkAt(x, y), this.toSpace(x, y));
    });
    c.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      const [x, y] = this.at(ev), before = this.toSpace(x, y);
      this.view.scale *= Math.exp(-ev.deltaY * 0.001);
      const after = this.toSpace(x, y);
      this.view.cx += before[0] - after[0]; this.view.cy += before[1] - after[1];
      this.draw();
    }, { passive: false });
  }

  hover(x, y, ev) { // a landmark's thumbnail beside the pointer (placed in CSS pixels)
    const k = this.landmarkAt(x, y), th = this.thumb, c = this.canvas;
    if (k === null) { th.classList.add("hidden"); return; }
    const src = this.thumbUrl(k);
    if (th.getAttribute("src") !== src) th.src = src;
    const x0 = c.offsetLeft + ev.offsetX, y0 = c.offsetTop + ev.offsetY, pane = c.offsetParent || c.parentElement;
    const left = x0 + 20 + 98 > pane.clientWidth ? x0 - 20 - 98 : x0 + 20; // stays in the map's panel
    th.style.left = `${left}px`; th.style.top = `${y0 + 10}px`;
    th.classList.remove("hidden");
  }
}
