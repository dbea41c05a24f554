// transfer4d viewer: three views (input depth + tracked mesh, motion skeleton, animated target) on one
// WebGL canvas (scissored viewports), one shared timeline, per-frame metric plots.
// Bundled by esbuild into one classic script (viewer/t4d-viewer.js) so the page also works from file://;
// the data comes from viewer/data.js (window.T4D_DATA = {meta, blobs: {name: base64}}), see export.py.
// Test hooks: window.T4D_READY, window.T4D_setFrame(i) (renders synchronously, returns ms),
// window.T4D_info, window.T4D_stats, window.T4D_meshFaces() (faces of the tracked mesh drawn at this frame).

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { Plots } from './plots.js';

const $ = (id) => document.getElementById(id);
const BACKGROUND = 0x1b1c21;
const t0 = performance.now();
window.T4D_READY = false;

function fail(message) {
  window.T4D_ERROR = message;
  const boot = $('boot');
  boot.hidden = false;
  boot.textContent = message;
}

function decodeBase64(s) {
  if (typeof Uint8Array.fromBase64 === 'function') return Uint8Array.fromBase64(s);
  const bin = atob(s);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

function blob(D, name, Type) {
  const s = D.blobs[name];
  if (s === undefined) return null;
  const u8 = decodeBase64(s);
  delete D.blobs[name]; // let the base64 string be collected
  if (Type === Uint8Array) return u8;
  return new Type(u8.buffer, u8.byteOffset, u8.byteLength / Type.BYTES_PER_ELEMENT);
}

// Turbo colour map (polynomial fit), depth → colour.
const POINT_VERTEX = /* glsl */ `
uniform float uSize;
uniform float uPixelScale;
uniform vec2 uDepth;
varying vec3 vColor;
vec3 turbo(float x) {
  const vec4 kr = vec4(0.13572138, 4.61539260, -42.66032258, 132.13108234);
  const vec4 kg = vec4(0.09140261, 2.19418839, 4.84296658, -14.18503333);
  const vec4 kb = vec4(0.10667330, 12.64194608, -60.58204836, 110.36276771);
  const vec2 kr2 = vec2(-152.94239396, 59.28637943);
  const vec2 kg2 = vec2(4.27729857, 2.82956604);
  const vec2 kb2 = vec2(-89.90310912, 27.34824973);
  x = clamp(x, 0.0, 1.0);
  vec4 v4 = vec4(1.0, x, x * x, x * x * x);
  vec2 v2 = v4.zw * v4.z;
  return vec3(dot(v4, kr) + dot(v2, kr2), dot(v4, kg) + dot(v2, kg2), dot(v4, kb) + dot(v2, kb2));
}
void main() {
  vec4 world = modelMatrix * vec4(position, 1.0);
  float depth = -world.z; // the sensor looks down -Z in the glTF frame
  vColor = turbo((depth - uDepth.x) / max(uDepth.y - uDepth.x, 1e-6));
  vec4 mv = viewMatrix * world;
  gl_Position = projectionMatrix * mv;
  gl_PointSize = clamp(uSize * uPixelScale / max(-mv.z, 1e-3), 1.0, 8.0);
}`;
const POINT_FRAGMENT = /* glsl */ `
varying vec3 vColor;
void main() { gl_FragColor = vec4(vColor, 1.0); }`;

function discTexture() {
  const n = 32;
  const data = new Uint8Array(n * n * 4);
  for (let y = 0; y < n; y++) {
    for (let x = 0; x < n; x++) {
      const r = Math.hypot(x - n / 2 + 0.5, y - n / 2 + 0.5) / (n / 2);
      const i = 4 * (y * n + x);
      data[i] = data[i + 1] = data[i + 2] = 255;
      data[i + 3] = r < 0.8 ? 255 : r < 1 ? Math.round(255 * (1 - r) / 0.2) : 0;
    }
  }
  const tex = new THREE.DataTexture(data, n, n);
  tex.needsUpdate = true;
  return tex;
}

// True when WebGL runs on a software rasteriser (SwiftShader / llvmpipe), probed on a throwaway context.
function softwareGL() {
  try {
    const gl = document.createElement('canvas').getContext('webgl2');
    if (!gl) return false;
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    const name = ext ? String(gl.getParameter(ext.UNMASKED_RENDERER_WEBGL)) : '';
    const lose = gl.getExtension('WEBGL_lose_context');
    if (lose) lose.loseContext();
    return /swiftshader|llvmpipe|software/i.test(name);
  } catch (err) {
    return false;
  }
}

function addLights(scene, from, to) {
  scene.add(new THREE.HemisphereLight(0xffffff, 0x30343c, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.8);
  sun.position.copy(from);
  sun.target.position.copy(to);
  scene.add(sun, sun.target);
}

function addGrid(scene, box, floorY) {
  const size = box.getSize(new THREE.Vector3());
  const span = Math.max(size.x, size.z, 0.5) * 2.5;
  const grid = new THREE.GridHelper(span, 20, 0x4a4f5a, 0x2c2f36);
  const c = box.getCenter(new THREE.Vector3());
  grid.position.set(c.x, floorY === undefined ? box.min.y : floorY, c.z);
  scene.add(grid);
}

// Frame a camera on a box, looking from `direction` (unit vector from the box centre towards the camera);
// `element` is the view's stage, whose aspect decides whether the width or the height limits the view.
function frameCamera(camera, controls, box, direction, element) {
  const centre = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 0.05);
  const rect = element.getBoundingClientRect();
  const aspect = rect.width > 0 && rect.height > 0 ? rect.width / rect.height : 1;
  const half = THREE.MathUtils.degToRad(camera.fov / 2);
  const halfFov = Math.min(half, Math.atan(Math.tan(half) * aspect));
  const dist = (radius / Math.sin(halfFov)) * 0.9; // the bounding sphere is loose: a little closer looks right
  camera.position.copy(centre).addScaledVector(direction, dist);
  camera.near = Math.max(dist / 100, 0.001);
  camera.far = dist * 100;
  camera.updateProjectionMatrix();
  controls.target.copy(centre);
  controls.update();
}

class Viewer {
  constructor(D) {
    this.meta = D.meta;
    const m = this.meta;
    this.fps = m.fps || 30;
    this.frames = Math.max(m.frames || 0, 1);
    this.frame = 0;
    this.playing = false;
    this.speed = 1;
    this.needsRender = true;
    this.stats = { renders: 0, lastRenderMs: 0, lastFrameMs: 0, maxFrameMs: 0, setFrames: 0 };
    this.canvas = $('gl');
    this.software = softwareGL();
    // MSAA roughly doubles the cost of software rendering (SwiftShader): only ask for it on a real GPU
    this.renderer = new THREE.WebGLRenderer({
      canvas: this.canvas, antialias: !this.software, preserveDrawingBuffer: true,
    });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setScissorTest(true);
    this.renderer.setClearColor(BACKGROUND, 1);

    const lo = new THREE.Vector3().fromArray(m.box.lo);
    const hi = new THREE.Vector3().fromArray(m.box.hi);
    this.sceneBox = new THREE.Box3(lo, hi);
    // normalised Int16 data live in [-1, 1]^3; this transform maps them into the box (metres, glTF frame)
    const quant = () => {
      const g = new THREE.Group();
      g.position.copy(lo).add(hi).multiplyScalar(0.5);
      g.scale.copy(hi).sub(lo).multiplyScalar(0.5).max(new THREE.Vector3(1e-6, 1e-6, 1e-6));
      return g;
    };

    this.sourceScene = new THREE.Scene();
    this.skeletonScene = new THREE.Scene();
    this.targetScene = new THREE.Scene();
    this.sourceCamera = new THREE.PerspectiveCamera(45, 1, 0.01, 100);
    this.targetCamera = new THREE.PerspectiveCamera(45, 1, 0.01, 100);
    this.views = [
      this.makeView('view-capture', this.sourceScene, this.sourceCamera),
      this.makeView('view-skeleton', this.skeletonScene, this.sourceCamera),
      this.makeView('view-target', this.targetScene, this.targetCamera),
    ];

    // the content box (what is really there) frames the source camera: seen from the sensor at the origin
    const centre = this.sceneBox.getCenter(new THREE.Vector3());
    const fromSensor = centre.lengthSq() > 1e-8 ? centre.clone().negate().normalize() : new THREE.Vector3(0, 0, 1);
    this.viewDirection = fromSensor.clone().add(new THREE.Vector3(0, 0.35, 0)).normalize();
    for (const v of this.views.slice(0, 2)) {
      frameCamera(this.sourceCamera, v.controls, this.sceneBox, this.viewDirection, v.stage);
    }
    for (const s of [this.sourceScene, this.skeletonScene]) {
      addLights(s, new THREE.Vector3(0, 0.3 * (hi.y - lo.y), 0), centre);
      addGrid(s, this.sceneBox, m.floor_y);
    }

    this.buildPoints(D, quant);
    this.buildMesh(D, quant);
    this.buildSkeleton(D);
    this.notes();
  }

  makeView(id, scene, camera) {
    const section = $(id);
    const stage = section.querySelector('.stage');
    const controls = new OrbitControls(camera, stage);
    controls.addEventListener('change', () => { this.needsRender = true; });
    return { section, stage, scene, camera, controls };
  }

  buildPoints(D, quant) {
    const m = this.meta;
    const pos = blob(D, 'points', Int16Array);
    if (!pos) return;
    this.pointOffsets = blob(D, 'point_offsets', Uint32Array);
    this.pointCounts = blob(D, 'point_counts', Uint32Array);
    const geo = new THREE.BufferGeometry();
    // the whole sequence sits in one GPU buffer; a frame is a draw range (no upload per frame)
    geo.setAttribute('position', new THREE.BufferAttribute(pos, 3, true));
    const mat = new THREE.ShaderMaterial({
      uniforms: {
        uSize: { value: m.points.point_size_m },
        uPixelScale: { value: 500 },
        uDepth: { value: new THREE.Vector2(...m.points.depth_range_m) },
      },
      vertexShader: POINT_VERTEX,
      fragmentShader: POINT_FRAGMENT,
    });
    this.points = new THREE.Points(geo, mat);
    this.points.frustumCulled = false;
    const g = quant();
    g.add(this.points);
    this.sourceScene.add(g);
    $('show-points').addEventListener('change', (e) => { this.points.visible = e.target.checked; this.needsRender = true; });
  }

  buildMesh(D, quant) {
    const m = this.meta;
    const traj = blob(D, 'mesh_positions', Int16Array);
    if (!traj) return;
    const faces = blob(D, 'mesh_faces', Uint32Array);
    this.meshFrames = m.mesh.frames;
    this.meshStride = m.mesh.vertices * 3;
    this.trajectory = traj;
    // float32 in [-1, 1], filled in place from the int16 sequence every frame (never re-allocated); float
    // vertices avoid a per-upload format conversion in ANGLE/SwiftShader (3 × snorm16 is often unsupported)
    const live = new Float32Array(this.meshStride);
    const attr = new THREE.BufferAttribute(live, 3);
    attr.setUsage(THREE.DynamicDrawUsage);
    this.meshAttr = attr;
    const geo = new THREE.BufferGeometry();
    geo.setAttribute('position', attr);
    geo.setIndex(new THREE.BufferAttribute(faces, 1));
    // a grown model (t4d track --fusion): faces come in the order the model grew, and frame t draws the
    // model as it was when t was tracked; the added surface is tinted orange
    this.meshFaceCounts = blob(D, 'mesh_face_counts', Uint32Array);
    const added = blob(D, 'mesh_added', Uint8Array);
    if (added) {
      const rgb = new Float32Array(added.length * 3).fill(1);
      for (let v = 0; v < added.length; v++) if (added[v]) { rgb[3 * v + 1] = 0.62; rgb[3 * v + 2] = 0.3; }
      geo.setAttribute('color', new THREE.BufferAttribute(rgb, 3));
    }
    // Lambert + one pass for double-sided transparency: several times cheaper than PBR on software GL
    const solid = new THREE.MeshLambertMaterial({
      color: 0xe8f0ff, flatShading: true, side: THREE.DoubleSide, transparent: true, opacity: 0.55,
      forceSinglePass: true, vertexColors: Boolean(added),
    });
    const faint = new THREE.MeshLambertMaterial({
      color: 0xb9c2d3, flatShading: true, side: THREE.DoubleSide, transparent: true, opacity: 0.35,
      depthWrite: false, forceSinglePass: true, vertexColors: Boolean(added),
    });
    this.mesh = new THREE.Mesh(geo, solid);
    this.sourceMesh = new THREE.Mesh(geo, faint);
    for (const [mesh, scene] of [[this.mesh, this.sourceScene], [this.sourceMesh, this.skeletonScene]]) {
      mesh.frustumCulled = false;
      const g = quant();
      g.add(mesh);
      scene.add(g);
    }
    $('show-mesh').addEventListener('change', (e) => { this.mesh.visible = e.target.checked; this.needsRender = true; });
    $('show-source').addEventListener('change', (e) => { this.sourceMesh.visible = e.target.checked; this.needsRender = true; });
  }

  buildSkeleton(D) {
    const m = this.meta;
    const joints = blob(D, 'joint_positions', Float32Array);
    if (!joints) return;
    const parents = blob(D, 'joint_parents', Int32Array);
    const J = parents.length;
    this.jointFrames = m.skeleton.frames;
    this.jointData = joints;
    this.bonePairs = [];
    for (let j = 0; j < J; j++) if (parents[j] >= 0) this.bonePairs.push(parents[j], j);
    const bonePos = new Float32Array(this.bonePairs.length * 3);
    const boneGeo = new THREE.BufferGeometry();
    this.boneAttr = new THREE.BufferAttribute(bonePos, 3).setUsage(THREE.DynamicDrawUsage);
    boneGeo.setAttribute('position', this.boneAttr);
    const bones = new THREE.LineSegments(boneGeo, new THREE.LineBasicMaterial({ color: 0xffd166, depthTest: false }));
    const jointPos = new Float32Array(J * 3);
    this.jointAttr = new THREE.BufferAttribute(jointPos, 3).setUsage(THREE.DynamicDrawUsage);
    const jointGeo = new THREE.BufferGeometry();
    jointGeo.setAttribute('position', this.jointAttr);
    const colours = new Float32Array(J * 3);
    for (let j = 0; j < J; j++) colours.set(j === 0 ? [1.0, 0.35, 0.35] : [1.0, 0.82, 0.4], 3 * j);
    jointGeo.setAttribute('color', new THREE.BufferAttribute(colours, 3));
    const jointsObj = new THREE.Points(jointGeo, new THREE.PointsMaterial({
      size: 9, sizeAttenuation: false, vertexColors: true, map: discTexture(), alphaTest: 0.5,
      depthTest: false, transparent: true,
    }));
    for (const o of [bones, jointsObj]) { o.frustumCulled = false; o.renderOrder = 10; }
    this.skeletonScene.add(bones, jointsObj);
  }

  async loadTarget(D) {
    const bytes = blob(D, 'glb', Uint8Array);
    if (!bytes) return;
    const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
    const gltf = await new Promise((resolve, reject) => new GLTFLoader().parse(buffer, '', resolve, reject));
    const root = gltf.scene;
    root.traverse((o) => {
      if (o.isMesh) {
        o.frustumCulled = false;
        const mat = o.material;
        if (mat && !mat.map && (!mat.name || mat.name === '')) {
          o.material = new THREE.MeshStandardMaterial({ color: 0xc9a27e, roughness: 0.75, metalness: 0.0 });
        }
      }
    });
    this.targetScene.add(root);
    this.helper = new THREE.SkeletonHelper(root);
    this.helper.visible = $('show-target-skeleton').checked;
    this.targetScene.add(this.helper);
    $('show-target-skeleton').addEventListener('change', (e) => { this.helper.visible = e.target.checked; this.needsRender = true; });
    let skinnedCount = 0;
    root.traverse((o) => { if (o.isSkinnedMesh) skinnedCount++; });
    const clip = gltf.animations[0];
    if (clip) {
      this.mixer = new THREE.AnimationMixer(root);
      this.action = this.mixer.clipAction(clip);
      this.action.play();
      this.clipDuration = clip.duration;
      this.targetFrames = Math.round(clip.duration * this.fps) + 1;
      this.frames = Math.max(this.frames, this.targetFrames);
      this.mixer.setTime(0);
    }
    // frame the camera on the whole motion, not only the rest pose: union of the skinned boxes of 9 poses
    const box = new THREE.Box3();
    const poses = clip ? 9 : 1;
    for (let k = 0; k < poses; k++) {
      if (clip) {
        this.action.time = (k / (poses - 1)) * Math.max(clip.duration - 1e-4, 0);
        this.mixer.update(0);
      }
      root.updateMatrixWorld(true);
      box.union(new THREE.Box3().setFromObject(root, true));
    }
    if (box.isEmpty()) box.copy(this.sceneBox);
    const centre = box.getCenter(new THREE.Vector3());
    frameCamera(this.targetCamera, this.views[2].controls, box, this.viewDirection, this.views[2].stage);
    addLights(this.targetScene, centre.clone().addScaledVector(this.viewDirection, box.getSize(new THREE.Vector3()).length() * 2), centre);
    addGrid(this.targetScene, box);
    const bones = this.helper.bones ? this.helper.bones.length : 0;
    $('info-target').textContent = `${skinnedCount} skinned mesh, ${bones} bones, ` +
      (clip ? `${this.targetFrames} frames` : 'no animation');
    if (!clip) $('note-target').textContent = 'result.glb has no animation: showing its rest pose.';
  }

  notes() {
    const m = this.meta;
    const has = m.has || {};
    const parts = [];
    if (has.points) parts.push(`≤${m.points.max_per_frame} pts/frame`);
    if (has.mesh) {
      parts.push(`mesh ${m.mesh.vertices} v` + (m.mesh.vertices < m.mesh.source_vertices ? ` (of ${m.mesh.source_vertices})` : ''));
      if (m.mesh.added_vertices) parts.push(`${m.mesh.added_vertices} v added by fusion (orange)`);
    }
    $('info-capture').textContent = parts.join(', ');
    if (!has.points && !has.mesh) $('note-capture').textContent = 'No input depth frames and no tracked mesh (see above).';
    else if (!has.points) $('note-capture').textContent = 'Input depth frames not available (see above).';
    else if (!has.mesh) $('note-capture').textContent = 'No tracked mesh yet (track.npz missing).';
    if (has.skeleton) $('info-skeleton').textContent = `${m.skeleton.joints} joints`;
    else $('note-skeleton').textContent = 'No motion skeleton yet (skeleton.npz missing).';
    if (!has.glb) $('note-target').textContent = 'No result.glb yet.';
    const missing = m.missing || [];
    if (missing.length) {
      const box = $('missing');
      box.hidden = false;
      box.textContent = 'Not shown: ';
      const ul = document.createElement('ul');
      for (const line of missing) {
        const li = document.createElement('li');
        li.textContent = line;
        ul.appendChild(li);
      }
      box.appendChild(ul);
    }
    const tables = $('scalar-tables');
    for (const [stage, values] of Object.entries(m.scalars || {})) {
      const t = document.createElement('table');
      const cap = document.createElement('caption');
      cap.textContent = stage;
      t.appendChild(cap);
      for (const [k, v] of Object.entries(values)) {
        const tr = t.insertRow();
        tr.insertCell().textContent = k;
        tr.insertCell().textContent = typeof v === 'number' ? String(Number(v.toPrecision(5))) : String(v ?? '–');
      }
      tables.appendChild(t);
    }
  }

  setFrame(i) {
    const t = Math.max(0, Math.min(this.frames - 1, Math.round(i)));
    this.frame = t;
    if (this.points) {
      const k = Math.min(t, this.pointCounts.length - 1);
      this.points.geometry.setDrawRange(this.pointOffsets[k], this.pointCounts[k]);
    }
    if (this.meshAttr) {
      const k = Math.min(t, this.meshFrames - 1);
      const live = this.meshAttr.array;
      const src = this.trajectory;
      const n = this.meshStride;
      const off = k * n;
      for (let i = 0; i < n; i++) live[i] = src[off + i] * (1 / 32767);
      this.meshAttr.needsUpdate = true;
      if (this.meshFaceCounts) this.mesh.geometry.setDrawRange(0, 3 * this.meshFaceCounts[k]);
    }
    if (this.jointAttr) {
      const k = Math.min(t, this.jointFrames - 1);
      const J = this.jointAttr.count;
      const frame = this.jointData.subarray(k * J * 3, (k + 1) * J * 3);
      this.jointAttr.array.set(frame);
      this.jointAttr.needsUpdate = true;
      const b = this.boneAttr.array;
      this.bonePairs.forEach((j, n) => { b[3 * n] = frame[3 * j]; b[3 * n + 1] = frame[3 * j + 1]; b[3 * n + 2] = frame[3 * j + 2]; });
      this.boneAttr.needsUpdate = true;
    }
    if (this.mixer) {
      // one keyframe per frame at t / fps; stay just inside the clip so the last frame does not wrap to 0
      this.action.time = Math.min(Math.min(t, this.targetFrames - 1) / this.fps, Math.max(this.clipDuration - 1e-4, 0));
      this.mixer.update(0);
    }
    $('scrub').value = String(t);
    $('frame-label').textContent = `frame ${t} / ${this.frames - 1}`;
    if (this.plots) this.plots.draw(t);
    this.needsRender = true;
  }

  render() {
    const start = performance.now();
    const canvas = this.canvas;
    const w = canvas.clientWidth;
    const h = canvas.clientHeight;
    const size = this.renderer.getSize(new THREE.Vector2());
    if (size.x !== w || size.y !== h) this.renderer.setSize(w, h, false);
    const base = canvas.getBoundingClientRect();
    this.renderer.setScissorTest(false);
    this.renderer.setClearColor(0x15161a, 1);
    this.renderer.clear();
    this.renderer.setScissorTest(true);
    this.renderer.setClearColor(BACKGROUND, 1);
    const pixelRatio = this.renderer.getPixelRatio();
    for (const v of this.views) {
      const r = v.stage.getBoundingClientRect();
      const x = r.left - base.left;
      const y = r.top - base.top;
      if (r.width < 2 || r.height < 2) continue;
      const bottom = h - (y + r.height);
      this.renderer.setViewport(x, bottom, r.width, r.height);
      this.renderer.setScissor(x, bottom, r.width, r.height);
      v.camera.aspect = r.width / r.height;
      v.camera.updateProjectionMatrix();
      if (this.points && v.scene === this.sourceScene) {
        this.points.material.uniforms.uPixelScale.value =
          (r.height * pixelRatio) / (2 * Math.tan(THREE.MathUtils.degToRad(v.camera.fov / 2)));
      }
      this.renderer.render(v.scene, v.camera);
    }
    this.needsRender = false;
    this.stats.renders++;
    this.stats.lastRenderMs = performance.now() - start;
  }

  tick(now) {
    if (this.playing) {
      const dt = this.lastTick === undefined ? 0 : (now - this.lastTick) / 1000;
      this.acc = (this.acc || 0) + dt * this.fps * this.speed;
      if (this.acc >= 1) {
        const steps = Math.floor(this.acc);
        this.acc -= steps;
        this.setFrame((this.frame + steps) % this.frames);
      }
    }
    this.lastTick = now;
    if (this.needsRender) this.render();
    requestAnimationFrame((t) => this.tick(t));
  }

  setPlaying(on) {
    this.playing = on;
    this.acc = 0;
    $('play').textContent = on ? '❚❚' : '▶';
  }

  wireTimeline() {
    const scrub = $('scrub');
    scrub.max = String(this.frames - 1);
    scrub.addEventListener('input', () => { this.setPlaying(false); this.setFrame(Number(scrub.value)); });
    $('play').addEventListener('click', () => this.setPlaying(!this.playing));
    $('speed').addEventListener('change', (e) => { this.speed = Number(e.target.value); });
    window.addEventListener('keydown', (e) => {
      const tag = e.target.tagName;
      if (tag === 'SELECT') return;
      if (e.code === 'Space') {
        if (tag === 'BUTTON') return; // a focused play button toggles on its own
        e.preventDefault();
        this.setPlaying(!this.playing);
        return;
      }
      if (tag === 'INPUT' && e.target.type === 'range') return; // the slider steps on its own arrow keys
      if (e.code === 'ArrowRight') { this.setPlaying(false); this.setFrame((this.frame + 1) % this.frames); }
      if (e.code === 'ArrowLeft') { this.setPlaying(false); this.setFrame((this.frame - 1 + this.frames) % this.frames); }
    });
    window.addEventListener('resize', () => { this.needsRender = true; });
    this.plots = new Plots($('plots'), this.meta.series, this.frames, (f) => { this.setPlaying(false); this.setFrame(f); });
  }
}

async function main() {
  const D = window.T4D_DATA;
  if (!D || !D.meta) {
    fail('viewer/data.js did not load: rerun `t4d view OUT` to export the data.');
    return;
  }
  $('boot').hidden = true;
  const viewer = new Viewer(D);
  try {
    await viewer.loadTarget(D);
  } catch (err) {
    $('note-target').textContent = `result.glb could not be loaded: ${err && err.message ? err.message : err}`;
    console.warn('result.glb:', err);
  }
  viewer.wireTimeline();
  viewer.setFrame(0);
  viewer.render();
  // sync = true waits for the GPU (a 1-pixel read-back) so the time includes rendering, for measurements
  window.T4D_setFrame = (i, sync = false) => {
    const start = performance.now();
    viewer.setFrame(i);
    viewer.render();
    if (sync) {
      const gl = viewer.renderer.getContext();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
    }
    const ms = performance.now() - start;
    const s = viewer.stats;
    s.setFrames++;
    s.lastFrameMs = ms;
    s.maxFrameMs = Math.max(s.maxFrameMs, ms);
    return ms;
  };
  window.T4D_play = (on) => viewer.setPlaying(on !== false);
  window.T4D_stats = viewer.stats;
  window.T4D_meshFaces = () => {
    if (!viewer.mesh) return 0;
    const geo = viewer.mesh.geometry;
    return Math.min(geo.drawRange.count, geo.index.count) / 3;
  };
  window.T4D_info = {
    frames: viewer.frames,
    softwareGL: viewer.software,
    has: viewer.meta.has,
    missing: viewer.meta.missing,
    targetFrames: viewer.targetFrames || 0,
    loadMs: performance.now() - t0,
  };
  requestAnimationFrame((t) => viewer.tick(t));
  window.T4D_READY = true;
}

main().catch((err) => {
  fail(`viewer failed: ${err && err.message ? err.message : err}`);
  console.error(err);
});
