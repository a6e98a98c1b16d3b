// The 3D view (three.js): the current mesh, orbit controls, and the generator's points, on the
// stage (stage.js: renderer, camera, lights, controls, resizing).
import * as THREE from "three";

import { fingerprint, metrics } from "./metrics.js";
import { Stage } from "./stage.js";

export class View3D extends Stage {
  constructor(el) {
    super(el);
    // Lambert shading: a cheap fragment shader keeps software WebGL (headless, remote) at 30 fps
    const material = new THREE.MeshLambertMaterial({ color: 0xbfc7d9, side: THREE.DoubleSide });
    this.mesh = new THREE.Mesh(new THREE.BufferGeometry(), material);
    this.scene.add(this.mesh);
    // the neighbouring cell's mesh near a Voronoi boundary (the cross-fade), drawn after the
    // shown one and without writing depth, so both stay visible where they overlap
    this.ghost = new THREE.Mesh(new THREE.BufferGeometry(), new THREE.MeshLambertMaterial({
      color: 0xbfc7d9, side: THREE.DoubleSide, transparent: true, depthWrite: false }));
    this.ghost.visible = false;
    this.ghost.renderOrder = 1;
    this.scene.add(this.ghost);
    // a mesh of the user's (dropped on the map), beside the space's mesh at its point
    this.compare = new THREE.Mesh(new THREE.BufferGeometry(),
                                  new THREE.MeshLambertMaterial({ color: 0xe8c48a, side: THREE.DoubleSide }));
    this.compare.visible = false;
    this.scene.add(this.compare);
    this.cloud = new THREE.Points(new THREE.BufferGeometry(),
                                  new THREE.PointsMaterial({ color: 0xd0402a, size: 0.012 }));
    this.cloud.visible = false;
    this.scene.add(this.cloud);
  }

  /** Show vertices (Float32Array, V * 3) of landmark's mesh with faces (Uint32Array, F * 3),
   * and, when ghost is {vertices, landmark, faces, opacity}, the neighbouring cell's mesh at
   * that opacity (the shown one at 1 minus it); ghost null hides it. */
  show(vertices, landmark, faces, ghost = null) {
    const t0 = performance.now();
    View3D.#put(this.mesh, vertices, landmark, faces);
    const a = ghost ? ghost.opacity : 0;
    this.mesh.material.transparent = a > 0;
    this.mesh.material.opacity = 1 - a;
    this.mesh.material.needsUpdate = true;
    this.ghost.visible = Boolean(ghost);
    if (ghost) {
      View3D.#put(this.ghost, ghost.vertices, ghost.landmark, ghost.faces);
      this.ghost.material.opacity = a;
    }
    metrics.ghostOpacity = a;
    metrics.ghostLandmark = ghost ? ghost.landmark : null;
    fingerprint(vertices, landmark);
    this.render();
    metrics.drawMs.push(performance.now() - t0);
  }

  static #put(mesh, vertices, landmark, faces) {
    const g = mesh.geometry;
    if (g.userData.landmark !== landmark || g.attributes.position?.count * 3 !== vertices.length) {
      const ng = new THREE.BufferGeometry();
      ng.setIndex(new THREE.BufferAttribute(faces, 1));
      ng.setAttribute("position", new THREE.BufferAttribute(new Float32Array(vertices), 3));
      ng.userData.landmark = landmark;
      g.dispose();
      mesh.geometry = ng;
    } else {
      g.attributes.position.array.set(vertices);
      g.attributes.position.needsUpdate = true;
    }
    mesh.geometry.computeVertexNormals();
    mesh.geometry.computeBoundingSphere();
  }

  /** Show a frame with precomputed normals, if the view already shows landmark's mesh at this
   * size (returns false otherwise: then call show). Playback only uploads two arrays a frame. */
  showFrame(vertices, normals, landmark) {
    const g = this.mesh.geometry;
    if (g.userData.landmark !== landmark || !g.attributes.normal || g.attributes.position.count * 3 !== vertices.length) {
      return false;
    }
    this.ghost.visible = false; // playback shows one mesh
    this.mesh.material.transparent = false;
    this.mesh.material.opacity = 1;
    g.attributes.position.array.set(vertices);
    g.attributes.normal.array.set(normals);
    g.attributes.position.needsUpdate = true;
    g.attributes.normal.needsUpdate = true;
    fingerprint(vertices, landmark);
    this.render();
    return true;
  }

  /** Vertex normals (Float32Array) of each of frames (Float32Arrays) of a mesh with faces. */
  static normals(frames, faces) {
    const tmp = new THREE.BufferGeometry();
    tmp.setIndex(new THREE.BufferAttribute(faces, 1));
    const out = frames.map((v) => {
      tmp.setAttribute("position", new THREE.BufferAttribute(v, 3));
      tmp.computeVertexNormals();
      return tmp.attributes.normal.array.slice();
    });
    tmp.dispose();
    return out;
  }

  /** Show a mesh (Float32Array V * 3, Uint32Array F * 3, working frame) beside the shown one,
   * or hide it (null). The view turns to look between the two. */
  setCompare(vertices, faces) {
    const was = this.compare.visible;
    this.compare.visible = Boolean(vertices);
    const dx = vertices ? 1.15 : 0; // the working frame is about one unit wide
    if (vertices) {
      const g = new THREE.BufferGeometry();
      g.setIndex(new THREE.BufferAttribute(faces, 1));
      g.setAttribute("position", new THREE.BufferAttribute(vertices, 3));
      g.computeVertexNormals();
      this.compare.geometry.dispose();
      this.compare.geometry = g;
      this.compare.position.set(dx, 0, 0);
    }
    // look between the two, from far enough to see both (and back when the mesh goes)
    const dir = this.camera.position.clone().sub(this.controls.target);
    if (vertices && !was) dir.multiplyScalar(1.7);
    if (!vertices && was) dir.multiplyScalar(1 / 1.7);
    this.controls.target.set(dx / 2, 0, 0);
    this.camera.position.copy(this.controls.target).add(dir);
    this.controls.update();
    metrics.compareVertices = vertices ? vertices.length / 3 : 0;
    this.render();
  }

  get cloudVisible() { return this.cloud.visible; }
  set cloudVisible(v) { this.cloud.visible = v; this.render(); }

  /** The generator's points (Float32Array, N * 3). */
  setCloud(points) {
    const g = this.cloud.geometry;
    g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(points), 3));
    g.computeBoundingSphere(); // else the sphere of the empty first draw culls the points for good
    this.render();
    metrics.cloudPoints = points.length / 3;
  }
}
