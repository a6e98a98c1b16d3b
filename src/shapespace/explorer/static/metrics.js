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
  compareVertices: 0, // vertices of the user's mesh shown beside the space's (a located file; 0: none)
  errors: [], // messages shown in the banner
  ghostOpacity: 0, // opacity of the neighbouring cell's mesh shown (0: none)
  ghostLandmark: null,
  gltf: null, // what three.js's GLTFLoader made of the last walk.glb checked (checkGltf)
};

export function fingerprint(vertices, landmark) {
  let sum = 0;
  for (let i = 0; i < vertices.length; i += 7) sum += vertices[i] * ((i % 13) + 1);
  metrics.vertexSum = sum;
  metrics.shownLandmark = landmark;
  metrics.version += 1;
}

/** What three.js's GLTFLoader makes of a GLB (ArrayBuffer): meshes, their morph targets,
 * animation clips and their durations, the opacities of the materials, and what three.js's own
 * AnimationMixer shows when it plays the first clip (at 1/4, 1/2 and 3/4 of it: the meshes
 * visible and the largest sum of their morph weights). Loaded on demand: the page never needs it. */
export async function checkGltf(buffer) {
  const { GLTFLoader } = await import("./vendor/loaders/GLTFLoader.js");
  const THREE = await import("three");
  const gltf = await new GLTFLoader().parseAsync(buffer, "");
  const meshes = [];
  gltf.scene.traverse((o) => { if (o.isMesh) meshes.push(o); });
  const played = [];
  if (gltf.animations.length) {
    const mixer = new THREE.AnimationMixer(gltf.scene);
    mixer.clipAction(gltf.animations[0]).play();
    const s = new THREE.Vector3();
    for (const f of [0.25, 0.5, 0.75]) {
      mixer.setTime(f * gltf.animations[0].duration);
      gltf.scene.updateMatrixWorld(true);
      const shown = meshes.filter((m) => m.getWorldScale(s).x > 0);
      const influence = shown.map((m) => (m.morphTargetInfluences || []).reduce((a, b) => a + b, 0));
      played.push({ shown: shown.length, influence: Math.max(0, ...influence) });
    }
  }
  metrics.gltf = {
    meshes: meshes.length,
    vertices: meshes.reduce((n, m) => n + m.geometry.attributes.position.count, 0),
    morphTargets: meshes.reduce((n, m) => n + (m.geometry.morphAttributes.position || []).length, 0),
    clips: gltf.animations.map((c) => ({ name: c.name, duration: c.duration, tracks: c.tracks.length })),
    opacities: [...new Set(meshes.map((m) => Math.round(m.material.opacity * 1000) / 1000))].sort(),
    transparent: meshes.filter((m) => m.material.transparent).length,
    played,
  };
  return metrics.gltf;
}
