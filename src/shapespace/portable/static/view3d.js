// The 3D view (three.js): each landmark's GLB (its mesh at its own place, its modes as morph
// targets), shown with morph target weights; the switch blend's neighbour as a transparent
// ghost; orbit controls. positions(k) computes on the CPU what the GPU draws: the GLB's base
// positions plus the weighted morph targets, in the GLB's frame. The stage (renderer, camera,
// lights, controls, resizing) is the explorer's (stage.js, copied into the site by portable/web.py).
import * as THREE from "three";

import { Stage } from "./stage.js";
import { GLTFLoader } from "./vendor/loaders/GLTFLoader.js";

const GREY = 0xbfc7d9; // the explorer's mesh color, for parts without a color of their own

/** A cheap material for software WebGL (headless, remote boxes): Lambert, keeping the file's
 * color, texture and vertex colors. */
function lambert(m, flat) {
  const plainWhite = !m.map && !m.vertexColors && m.color && m.color.r === 1 && m.color.g === 1 && m.color.b === 1;
  return new THREE.MeshLambertMaterial({
    color: m.color && !plainWhite ? m.color.clone() : new THREE.Color(GREY), map: m.map || null,
    vertexColors: Boolean(m.vertexColors), side: THREE.DoubleSide, flatShading: flat,
  });
}

/** (4, 4) Matrix4 of a Normalization {rotation (3x3 rows), scale, offset}: x' = s R x - offset. */
function normalizationMatrix(n) {
  const R = n.rotation, s = n.scale, o = n.offset;
  return new THREE.Matrix4().set(
    s * R[0][0], s * R[0][1], s * R[0][2], -o[0],
    s * R[1][0], s * R[1][1], s * R[1][2], -o[1],
    s * R[2][0], s * R[2][1], s * R[2][2], -o[2],
    0, 0, 0, 1);
}

export class View3D extends Stage {
  constructor(el) {
    super(el);
    this.loader = new GLTFLoader();
    this.landmarks = new Map(); // k -> the loaded landmark (see load)
    this.shown = null; this.ghost = null; // k of the shown mesh and of the ghost
  }

  /** Load landmark k's GLB (url) once, with m modes; `normalization` (optional: the landmark's
   * file frame -> the space's working frame) places it in the view, else its bounding box is
   * centred with its longest side 1. */
  async load(k, url, m, normalization = null) {
    const gltf = await this.loader.loadAsync(url);
    const root = gltf.scene;
    root.updateMatrixWorld(true);
    const toRoot = new THREE.Matrix4().copy(root.matrixWorld).invert();
    const parts = [];
    root.traverse((o) => {
      if (!o.isMesh) return;
      const g = o.geometry, flat = !g.attributes.normal;
      o.material = Array.isArray(o.material) ? o.material.map((x) => lambert(x, flat)) : lambert(o.material, flat);
      o.frustumCulled = false; // the morphs move it past its rest bounding sphere
      const targets = g.morphAttributes.position || [];
      if (targets.length < m || !o.morphTargetInfluences) {
        throw new Error(`${url}: a mesh with ${targets.length} morph targets, ${m} modes expected`);
      }
      parts.push({ mesh: o, base: g.attributes.position, targets: targets.slice(0, m), relative: g.morphTargetsRelative,
                   matrix: new THREE.Matrix4().multiplyMatrices(toRoot, o.matrixWorld) });
    });
    const holder = new THREE.Group();
    holder.add(root);
    holder.matrixAutoUpdate = false;
    if (normalization) holder.matrix.copy(normalizationMatrix(normalization));
    else {
      const box = new THREE.Box3().setFromObject(root), c = box.getCenter(new THREE.Vector3()), s = box.getSize(new THREE.Vector3());
      const L = Math.max(s.x, s.y, s.z) || 1;
      holder.matrix.makeScale(1 / L, 1 / L, 1 / L).multiply(new THREE.Matrix4().makeTranslation(-c.x, -c.y, -c.z));
    }
    this.scene.add(holder);
    // its shader program now, not at its first drag (the morph target count is part of it)
    try { this.renderer.compile(this.scene, this.camera); } catch (e) { /* compiled at first draw */ }
    holder.visible = false;
    const vertices = parts.reduce((n, p) => n + p.base.count, 0);
    const lm = { k, holder, parts, m, vertices, weights: new Float32Array(m), opacity: 1 };
    this.landmarks.set(k, lm);
    return lm;
  }

  loaded(k) { return this.landmarks.has(k); }

  /** Point the camera at landmark k's mesh (its bounding sphere fills the view), from where it
   * looks now (at first: from the front left, above). */
  frame(k) {
    const lm = this.landmarks.get(k);
    lm.holder.updateMatrixWorld(true);
    const sphere = new THREE.Box3().setFromObject(lm.holder).getBoundingSphere(new THREE.Sphere());
    const fov = THREE.MathUtils.degToRad(this.camera.fov) / 2, fit = Math.min(fov, Math.atan(Math.tan(fov) * this.camera.aspect));
    const dir = this.camera.position.clone().sub(this.controls.target).normalize();
    this.controls.target.copy(sphere.center);
    this.camera.position.copy(sphere.center).addScaledVector(dir, (1.08 * sphere.radius) / Math.sin(fit));
    this.camera.near = sphere.radius / 100; this.camera.far = sphere.radius * 100;
    this.camera.updateProjectionMatrix();
    this.controls.update();
  }

  static #setWeights(lm, w) {
    lm.weights.set(w);
    for (const p of lm.parts) {
      const inf = p.mesh.morphTargetInfluences;
      for (let i = 0; i < lm.m; i++) inf[i] = w[i];
    }
  }

  static #setOpacity(lm, a, ghost) {
    lm.opacity = a;
    for (const p of lm.parts) {
      p.mesh.renderOrder = ghost ? 1 : 0; // the ghost after the shown mesh, without writing depth
      for (const mat of Array.isArray(p.mesh.material) ? p.mesh.material : [p.mesh.material]) {
        const transparent = a < 1;
        if (mat.transparent !== transparent) mat.needsUpdate = true;
        mat.transparent = transparent; mat.opacity = a; mat.depthWrite = !ghost;
      }
    }
  }

  /** Show landmark k's mesh with weights w (its modes'), and ghost ({k, weights, opacity}, k's
   * neighbour) at that opacity, k's at 1 minus it; ghost null shows k's alone. Loaded ones only. */
  show(k, w, ghost = null) {
    for (const [j, lm] of this.landmarks) lm.holder.visible = j === k || (ghost !== null && j === ghost.k);
    const lm = this.landmarks.get(k);
    View3D.#setWeights(lm, w);
    View3D.#setOpacity(lm, ghost ? 1 - ghost.opacity : 1, false);
    if (ghost) {
      const g = this.landmarks.get(ghost.k);
      View3D.#setWeights(g, ghost.weights);
      View3D.#setOpacity(g, ghost.opacity, true);
    }
    this.shown = k; this.ghost = ghost ? ghost.k : null;
    this.render();
  }

  /** [{landmark, opacity, weights}] of the meshes drawn (the shown one first). */
  visible() {
    return [...this.landmarks.values()].filter((lm) => lm.holder.visible)
      .sort((a, b) => (a.k === this.shown ? -1 : b.k === this.shown ? 1 : 0))
      .map((lm) => ({ landmark: lm.k, opacity: lm.opacity, weights: Array.from(lm.weights) }));
  }

  /** Landmark k's vertices (Float32Array, all its parts in file order, x y z each) with the
   * weights last shown, in the GLB's frame: base + sum_i w_i * target_i, as the GPU draws them. */
  positions(k) {
    const lm = this.landmarks.get(k);
    const out = new Float32Array(lm.vertices * 3), v = new THREE.Vector3();
    let o = 0;
    for (const p of lm.parts) {
      const n = p.base.count, w = lm.weights;
      const baseW = p.relative ? 1 : 1 - w.reduce((a, b) => a + b, 0);
      for (let i = 0; i < n; i++) {
        let x = baseW * p.base.getX(i), y = baseW * p.base.getY(i), z = baseW * p.base.getZ(i);
        for (let j = 0; j < lm.m; j++) {
          const t = p.targets[j], wj = w[j];
          if (wj === 0) continue;
          x += wj * t.getX(i); y += wj * t.getY(i); z += wj * t.getZ(i);
        }
        v.set(x, y, z).applyMatrix4(p.matrix);
        out[o++] = v.x; out[o++] = v.y; out[o++] = v.z;
      }
    }
    return out;
  }
}
