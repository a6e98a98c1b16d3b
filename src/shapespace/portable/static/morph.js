// The bake's arithmetic (space.bake_folder's docstring): the weights of a landmark's modes at a point
// (bilinear on its grid, the point clamped to the grid) and along an edge (linear in t), the
// landmark shown at a point (the nearest position), the switch blend's neighbour and opacity,
// and the landmarks' colors. Plain functions of plain arrays: no DOM, no three.js.

/** Float32Array (ny * nx * m) of landmark `lm`'s grid in its .bin (an ArrayBuffer). */
export function gridArray(bin, lm) {
  const [ny, nx] = lm.grid.shape;
  return floats(bin, lm.grid.offset, ny * nx * lm.modes);
}

/** Float32Array (S * m) of landmark `lm`'s edge `e` ({to, samples, offset}) in its .bin. */
export function edgeArray(bin, lm, e) {
  return floats(bin, e.offset, e.samples * lm.modes);
}

function floats(bin, offset, n) {
  if (offset + 4 * n > bin.byteLength) throw new Error(`a weight block past the end of its .bin (${offset} + ${4 * n} > ${bin.byteLength} bytes)`);
  if (offset % 4 === 0) return new Float32Array(bin, offset, n);
  const out = new Float32Array(n), dv = new DataView(bin, offset, 4 * n); // an unaligned block
  for (let i = 0; i < n; i++) out[i] = dv.getFloat32(4 * i, true);
  return out;
}

/** The m weights at point p on a grid {origin, step, shape: [ny, nx]} of values g (ny*nx*m):
 * bilinear between the four nodes around p, p clamped to the grid. */
export function gridWeights(grid, g, m, p, out = new Float32Array(m)) {
  const [ny, nx] = grid.shape, h = grid.step;
  const cell = (u, n) => {
    u = Math.min(Math.max(u, 0), n - 1);
    const i = Math.min(Math.floor(u), Math.max(n - 2, 0));
    return [i, n > 1 ? u - i : 0, Math.min(i + 1, n - 1)];
  };
  const [c0, fu, c1] = cell((p[0] - grid.origin[0]) / h, nx);
  const [r0, fv, r1] = cell((p[1] - grid.origin[1]) / h, ny);
  const w00 = (1 - fu) * (1 - fv), w01 = fu * (1 - fv), w10 = (1 - fu) * fv, w11 = fu * fv;
  const a = (r0 * nx + c0) * m, b = (r0 * nx + c1) * m, c = (r1 * nx + c0) * m, d = (r1 * nx + c1) * m;
  for (let i = 0; i < m; i++) out[i] = w00 * g[a + i] + w01 * g[b + i] + w10 * g[c + i] + w11 * g[d + i];
  return out;
}

/** The m weights at t in [0, 1] along an edge of S samples e (S*m), sample s at t = s / (S - 1). */
export function edgeWeights(e, S, m, t, out = new Float32Array(m)) {
  const u = Math.min(Math.max(t, 0), 1) * (S - 1);
  const i = Math.min(Math.floor(u), Math.max(S - 2, 0)), f = S > 1 ? u - i : 0, j = Math.min(i + 1, S - 1);
  for (let k = 0; k < m; k++) out[k] = (1 - f) * e[i * m + k] + f * e[j * m + k];
  return out;
}

/** {k, l, dist}: the landmark whose Voronoi cell holds x (the nearest position), the other one
 * whose bisector with k is nearest to x, and x's distance to that bisector (the explorer's
 * Session.boundary). l is -1 with a single landmark. */
export function boundary(positions, x) {
  let k = 0, best = Infinity;
  const d2 = positions.map((p) => (p[0] - x[0]) ** 2 + (p[1] - x[1]) ** 2);
  d2.forEach((d, i) => { if (d < best) { best = d; k = i; } });
  let l = -1, dist = Infinity;
  positions.forEach((p, i) => {
    if (i === k) return;
    const sep = Math.hypot(p[0] - positions[k][0], p[1] - positions[k][1]);
    const delta = (d2[i] - d2[k]) / (2 * Math.max(sep, 1e-12));
    if (delta < dist) { dist = delta; l = i; }
  });
  return { k, l, dist };
}

/** The neighbour's opacity at distance `dist` from the boundary in a band of half-width `width`:
 * 1/2 on the boundary, 0 from the band's edge on (the shown mesh has 1 minus it). */
export function ghostOpacity(dist, width) {
  if (!(width > 0) || dist >= width) return 0;
  return 0.5 * (1 - Math.max(dist, 0) / width);
}

/** Is p inside the counter-clockwise polygon `poly` (on its outline counts as inside)? */
export function inside(poly, p) {
  for (let i = 0; i < poly.length; i++) {
    const a = poly[i], b = poly[(i + 1) % poly.length];
    if ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) < -1e-12) return false;
  }
  return true;
}

/** p, or the nearest point of the convex outline `hull` when p lies outside it. */
export function clampToHull(hull, p) {
  if (hull.length < 3 || inside(hull, p)) return [p[0], p[1]];
  let best = null, bd = Infinity;
  hull.forEach((a, i) => {
    const b = hull[(i + 1) % hull.length], ex = b[0] - a[0], ey = b[1] - a[1];
    const t = Math.min(Math.max(((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / (ex * ex + ey * ey || 1), 0), 1);
    const q = [a[0] + t * ex, a[1] + t * ey], d = (q[0] - p[0]) ** 2 + (q[1] - p[1]) ** 2;
    if (d < bd) { bd = d; best = q; }
  });
  return best;
}

/** n light colors [r, g, b] (0-255) for the landmarks' cells: render.landmark_palette's (the
 * report's and the explorer's), hue steps of 222.5 degrees at lightness 0.82, saturation 0.55. */
export function palette(n) {
  const hls = (h, l, s) => { // Python's colorsys.hls_to_rgb
    if (s === 0) return [l, l, l];
    const m2 = l <= 0.5 ? l * (1 + s) : l + s - l * s, m1 = 2 * l - m2;
    const v = (hue) => {
      hue = ((hue % 1) + 1) % 1;
      if (hue < 1 / 6) return m1 + (m2 - m1) * hue * 6;
      if (hue < 0.5) return m2;
      if (hue < 2 / 3) return m1 + (m2 - m1) * (2 / 3 - hue) * 6;
      return m1;
    };
    return [v(h + 1 / 3), v(h), v(h - 1 / 3)];
  };
  return Array.from({ length: n }, (_, i) => hls(((i * 222.5) % 360) / 360, 0.82, 0.55).map((c) => Math.round(c * 255)));
}
