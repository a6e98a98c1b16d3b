// Measurements of the page, for the tests and the latency benchmark only (the app never reads
// them back): what the 3D view shows, how often the map was drawn, timings, errors shown.
// Exposed as window.shapespace.metrics by main.js.
export const metrics = {
  version: 0, // meshes drawn in the 3D view so far
  vertexSum: 0, // a cheap fingerprint of the vertices shown last
  shownLandmark: null, // the landmark whose mesh the 3D view shows
  mapDraws: 0,
  latencies: [], // ms from a pointer move to its new vertices drawn
  serverMs: [], // the server's own time for each of those moves
  drawMs: [], // ms of normals + draw in the page per mesh shown
  playFps: null, // frames per second of the last finished playback
  playFrames: 0, // frames it showed
  cloudPoints: 0, // generator points shown last in the 3D view
  errors: [], // messages shown in the banner
};

export function fingerprint(vertices, landmark) {
  let sum = 0;
  for (let i = 0; i < vertices.length; i += 7) sum += vertices[i] * ((i % 13) + 1);
  metrics.vertexSum = sum;
  metrics.shownLandmark = landmark;
  metrics.version += 1;
}
