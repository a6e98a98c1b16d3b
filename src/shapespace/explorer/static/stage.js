// The 3D view's stage (three.js), shared by the explorer's view3d.js and the static page of a
// baked space (portable/web.py copies this file into the site): a renderer in the element, a
// white scene lit from the sky and by a sun that moves with the camera, the camera (the working
// frame: y up, -z forward) and its orbit controls; the drawing follows the element's size.
import * as THREE from "three";
import { OrbitControls } from "./vendor/OrbitControls.js";

export class Stage {
  constructor(el) {
    this.el = el;
    // no MSAA: on software WebGL (headless, remote boxes) it multiplies the cost of every frame
    this.renderer = new THREE.WebGLRenderer({ antialias: false });
    this.renderer.setPixelRatio(1);
    this.renderer.setSize(Math.max(1, el.clientWidth), Math.max(1, el.clientHeight));
    el.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xffffff);
    this.camera = new THREE.PerspectiveCamera(30, Math.max(1, el.clientWidth) / Math.max(1, el.clientHeight), 0.01, 50);
    this.camera.position.set(-1.4, 1.0, -2.0);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener("change", () => this.render());
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8088a0, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(-1, 2, -1.5);
    this.camera.add(sun);
    this.scene.add(this.camera);
    this.renders = 0; // frames drawn
  }

  render() { this.renderer.render(this.scene, this.camera); this.renders += 1; }

  /** Follow the element's displayed size (the page's layout): the drawing buffer, the camera's
   * aspect, a new frame. True when the size changed. */
  resize() {
    const w = Math.max(1, this.el.clientWidth), h = Math.max(1, this.el.clientHeight);
    const size = this.renderer.getSize(new THREE.Vector2());
    if (size.x === w && size.y === h) return false;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
    return true;
  }
}
