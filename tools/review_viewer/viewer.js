// The review page's 3D viewer: one WebGL renderer that shows one avatar glb at a time, with
// orbit controls and access to every morph target. Bundled by build.mjs into a classic script
// (the page also works from file://, where ES modules do not load) that defines
// window.GanheadViewer.
import {
  AmbientLight,
  Box3,
  Color,
  DirectionalLight,
  PerspectiveCamera,
  REVISION,
  SRGBColorSpace,
  Scene,
  Vector3,
  WebGLRenderer,
} from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

class Viewer {
  constructor(canvas) {
    this.canvas = canvas;
    // preserveDrawingBuffer: the page (and its browser test) can read the pixels it shows
    this.renderer = new WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.outputColorSpace = SRGBColorSpace; // no tone mapping: the albedo's colours as authored
    this.scene = new Scene();
    this.scene.background = new Color(0x2b2d31);
    this.scene.add(new AmbientLight(0xffffff, 0.8));
    const key = new DirectionalLight(0xffffff, 2.0);
    key.position.set(0.6, 0.8, 1.2);
    this.scene.add(key);
    const rim = new DirectionalLight(0xffffff, 0.8);
    rim.position.set(-0.8, 0.4, -0.6);
    this.scene.add(rim);
    this.camera = new PerspectiveCamera(30, 1, 0.01, 100);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener('change', () => this.render());
    this.loader = new GLTFLoader();
    this.root = null;
    this.morphs = [];
  }

  resize() {
    const w = this.canvas.clientWidth || 640;
    const h = this.canvas.clientHeight || 480;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  clear() {
    if (this.root) {
      this.scene.remove(this.root);
      this.root.traverse((o) => {
        if (o.geometry) o.geometry.dispose();
        const mats = o.material ? (Array.isArray(o.material) ? o.material : [o.material]) : [];
        for (const m of mats) {
          for (const k of ['map', 'normalMap']) if (m[k]) m[k].dispose();
          m.dispose();
        }
      });
    }
    this.root = null;
    this.morphs = [];
  }

  // Load a glb; resolves to a summary: meshes, skins, bones, morph target names, textures.
  async load(url) {
    this.clear();
    const gltf = await this.loader.loadAsync(url);
    this.root = gltf.scene;
    this.scene.add(this.root);
    const meshes = [];
    const bones = new Set();
    const textures = new Set();
    let skins = 0;
    this.root.traverse((o) => {
      if (o.isBone) bones.add(o.name);
      if (!o.isMesh) return;
      if (o.isSkinnedMesh) skins += 1;
      const names = o.morphTargetDictionary ? Object.keys(o.morphTargetDictionary) : [];
      meshes.push({ name: o.name, morphs: names.length });
      for (const name of names) this.morphs.push({ mesh: o, name, index: o.morphTargetDictionary[name] });
      const mats = Array.isArray(o.material) ? o.material : [o.material];
      for (const m of mats) for (const k of ['map', 'normalMap']) if (m && m[k]) textures.add(`${k}:${m[k].uuid}`);
    });
    // the skin's targets first (the expressions a reviewer tries), then the other parts'
    const skinFirst = (m) => (m.mesh.userData && m.mesh.userData.part === 'skin' ? 0 : 1);
    this.morphs.sort((a, b) => skinFirst(a) - skinFirst(b));
    this.frame();
    return {
      meshes,
      skins,
      bones: [...bones].sort(),
      morphTargets: this.morphs.map((m) => `${m.mesh.name}/${m.name}`),
      textures: [...textures].length,
    };
  }

  frame() {
    const box = new Box3().setFromObject(this.root);
    const centre = box.getCenter(new Vector3());
    const size = box.getSize(new Vector3()).length();
    this.controls.target.copy(centre);
    this.camera.position.set(centre.x + size * 0.35, centre.y + size * 0.1, centre.z + size * 1.6);
    this.camera.near = size / 100;
    this.camera.far = size * 100;
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.resize();
  }

  // Set morph target `index` of this.morphs (0..1); returns the influence now in effect.
  setMorph(index, value) {
    const m = this.morphs[index];
    m.mesh.morphTargetInfluences[m.index] = value;
    this.render();
    return m.mesh.morphTargetInfluences[m.index];
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }
}

window.GanheadViewer = { Viewer, threeRevision: REVISION };
