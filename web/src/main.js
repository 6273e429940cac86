// NeuroAnimator's live viewer: an exported emulator (ONNX, the whole super step) runs in the
// page with onnxruntime-web; three.js draws its key points, interpolated between super steps
// at the display's frame rate. The page reads models/index.json and models/NAME.json (written
// by `neuroanimator view`, see src/neuroanimator/viewer.py).
import './style.css';
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import * as ort from 'onnxruntime-web/wasm';

ort.env.wasm.numThreads = 1; // no cross-origin isolation needed; the models are tiny
ort.env.logLevel = 'error';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);

// ---- the emulator ----------------------------------------------------------------------
class Emulator {
  constructor(session, m) {
    this.session = session;
    this.m = m;
    this.S = m.state_names.length;
    this.U = m.control_names.length;
    this.F = m.force_names.length;
    this.P = m.point_names.length;
    this.times = [];
  }

  static async load(m) {
    // `neuroanimator view` writes the graphs already optimized (export_onnx(optimize=True)):
    // optimizing them again here took most of a free body's first load
    const session = await ort.InferenceSession.create(`models/${m.onnx}`, {
      executionProviders: ['wasm'],
      graphOptimizationLevel: 'disabled',
    });
    return new Emulator(session, m);
  }

  // One super step of one sample: state, control, force (arrays) -> {state, points,
  // envelope}: envelope is the step's training-envelope score (above 1: outside the data the
  // emulator was checked on), or null where the export has no uncertainty model.
  async step(s, u, f) {
    const feeds = {
      state: new ort.Tensor('float32', Float32Array.from(s), [1, this.S]),
      control: new ort.Tensor('float32', Float32Array.from(u), [1, this.U]),
      force: new ort.Tensor('float32', Float32Array.from(f), [1, this.F]),
    };
    const t0 = performance.now();
    const out = await this.session.run(feeds);
    this.times.push(performance.now() - t0);
    if (this.times.length > 100) this.times.shift();
    return {
      state: Array.from(out.next_state.data),
      points: Array.from(out.points.data),
      envelope: out.envelope ? out.envelope.data[0] : null,
    };
  }

  stepMs() {
    if (!this.times.length) return NaN;
    const t = [...this.times].sort((a, b) => a - b);
    return t[Math.floor(t.length / 2)];
  }
}

// ---- drawing key points --------------------------------------------------------------------
const UP = new THREE.Vector3(0, 1, 0);

class Drawing {
  // Meshes that follow the key points (flat array P*3), plus the sketch's fixed anchors.
  constructor(m, color) {
    this.m = m;
    this.group = new THREE.Group();
    const sk = m.sketch;
    const L = m.length;
    this.anchors = (sk.anchors || []).flat();
    const mat = (c, extra = {}) =>
      new THREE.MeshStandardMaterial({ color: c, roughness: 0.55, metalness: 0.1, ...extra });
    this.spheres = (sk.spheres || []).map((i) => {
      const mesh = new THREE.Mesh(new THREE.SphereGeometry(0.035 * L, 20, 14), mat(color));
      this.group.add(mesh);
      return { i, mesh };
    });
    this.links = (sk.links || []).map(([a, b]) => {
      const mesh = new THREE.Mesh(new THREE.CylinderGeometry(0.018 * L, 0.018 * L, 1, 16), mat('#d8dde3'));
      this.group.add(mesh);
      return { a, b, mesh };
    });
    this.solids = (sk.solids || []).map((s) => {
      const geo = new THREE.BufferGeometry();
      geo.setAttribute('position', new THREE.BufferAttribute(new Float32Array(s.faces.length * 9), 3));
      const mesh = new THREE.Mesh(geo, mat(s.color || color, { side: THREE.DoubleSide, flatShading: true }));
      this.group.add(mesh);
      return { s, geo, mesh };
    });
    this.surface = null;
    if (sk.surface) {
      const geo = new THREE.BufferGeometry();
      geo.setAttribute('position', new THREE.BufferAttribute(new Float32Array(m.point_names.length * 3), 3));
      geo.setIndex(sk.surface.faces.flat());
      const mesh = new THREE.Mesh(geo, mat(sk.surface.color, { side: THREE.DoubleSide, roughness: 0.35 }));
      this.group.add(mesh);
      this.surface = { geo, mesh };
    }
    this.points = null;
  }

  pt(i) {
    const p = this.points;
    const n = p.length / 3;
    if (i < n) return new THREE.Vector3(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    const k = i - n;
    return new THREE.Vector3(this.anchors[3 * k], this.anchors[3 * k + 1], this.anchors[3 * k + 2]);
  }

  update(points) {
    this.points = points;
    for (const { i, mesh } of this.spheres) mesh.position.copy(this.pt(i));
    for (const { a, b, mesh } of this.links) {
      const pa = this.pt(a);
      const d = this.pt(b).sub(pa);
      const len = d.length();
      mesh.position.copy(pa).addScaledVector(d, 0.5);
      mesh.scale.set(1, Math.max(len, 1e-6), 1);
      if (len > 1e-9) mesh.quaternion.setFromUnitVectors(UP, d.divideScalar(len));
    }
    for (const { s, geo } of this.solids) {
      const pos = geo.attributes.position.array;
      let k = 0;
      for (const tri of s.faces) {
        for (const j of tri) {
          const v = this.pt(s.points[j]);
          pos[k++] = v.x; pos[k++] = v.y; pos[k++] = v.z;
        }
      }
      geo.attributes.position.needsUpdate = true;
      geo.computeVertexNormals();
      geo.computeBoundingSphere();
    }
    if (this.surface) {
      this.surface.geo.attributes.position.array.set(points);
      this.surface.geo.attributes.position.needsUpdate = true;
      this.surface.geo.computeVertexNormals();
      this.surface.geo.computeBoundingSphere();
    }
  }

  centroid() {
    const p = this.points;
    const c = new THREE.Vector3();
    const n = p.length / 3;
    for (let i = 0; i < n; i++) c.add(new THREE.Vector3(p[3 * i], p[3 * i + 1], p[3 * i + 2]));
    return c.divideScalar(n);
  }

  dispose() {
    this.group.traverse((o) => {
      if (o.geometry) o.geometry.dispose();
      if (o.material) o.material.dispose();
    });
  }
}

const lerp = (a, b, t) => a.map((x, i) => x + (b[i] - x) * t);

// ---- the app ---------------------------------------------------------------------------------
// Antialiasing where the GPU is real; a software rasterizer (headless Chromium's SwiftShader)
// spends most of each frame on it.
function gpuName() {
  const gl = document.createElement('canvas').getContext('webgl2');
  if (!gl) return '';
  const info = gl.getExtension('WEBGL_debug_renderer_info');
  return String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
}
const gpu = gpuName();
const software = /swiftshader|llvmpipe|software/i.test(gpu);
const renderer = new THREE.WebGLRenderer({ antialias: !software });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
renderer.setScissorTest(true);
$('view').appendChild(renderer.domElement);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(45, 1, 0.01, 500);
camera.up.set(0, 0, 1);
const orbit = new OrbitControls(camera, renderer.domElement);
orbit.enableDamping = true;
scene.add(new THREE.HemisphereLight(0xdde8f5, 0x3a3328, 1.4));
const sun = new THREE.DirectionalLight(0xffffff, 1.8);
sun.position.set(3, -4, 8);
scene.add(sun);
let world = new THREE.Group();
scene.add(world);

const api = {
  gpu,
  ready: false,
  errors: [],
  model: null,
  mode: 'live',
  frames: 0,
};
window.neuroanimator = api;

function fail(e) {
  const msg = String(e && e.message ? e.message : e);
  api.errors.push(msg);
  $('error').hidden = false;
  $('error').textContent = msg;
  console.error(e);
}

let M = null; // the manifest
let emu = null;
let emuDraw = null;
let teacherDraw = null;
let sim = null; // the running state
const pressed = new Set();
const drag = { active: false, index: -1, target: null };
let dragLine = null;
// the ground's grid, or the dolphin's sea floor (groundGrid), around the camera, out to 70 % of
// the way through the fog: a GridHelper of 800 lines out to 200 m, most of them fogged away, held
// the lander's page to 44 frames a second unpaced in SwiftShader, which also dropped the lines
// near the camera
let ground = null;
const GROUND_EVERY = 5; // metres between the far lines, and the steps the grid moves in

function groundGrid(near, far, lineColor, bgColor, every = GROUND_EVERY) {
  // the ground's lines around the origin (moved with the camera, `every` metres at a time):
  // every `every` metres out to `far`, and every metre within `near`, fading out toward the
  // background's colour, drawn as short pieces (SwiftShader drops lines that pass far behind the
  // camera); one line a metre out to the fog's end took the truck's page to 48 frames a second
  const v = [];
  const c = [];
  const line = new THREE.Color(lineColor);
  const bg = new THREE.Color(bgColor);
  const tint = new THREE.Color();
  const put = (x, y, major) => {
    v.push(x, y, 0);
    tint.copy(line);
    if (!major) tint.lerp(bg, Math.min(1, Math.hypot(x, y) / near) ** 2);
    c.push(tint.r, tint.g, tint.b);
  };
  for (let i = -far; i <= far; i++) {
    const major = i % every === 0;
    const r = major ? far : near;
    const piece = major ? 10 : 2;
    if (Math.abs(i) > r) continue;
    for (let j = -r; j < r; j += piece) {
      const k = Math.min(j + piece, r);
      put(i, j, major); put(i, k, major); put(j, i, major); put(k, i, major);
    }
  }
  const geo = new THREE.BufferGeometry();
  geo.setAttribute('position', new THREE.Float32BufferAttribute(v, 3));
  geo.setAttribute('color', new THREE.Float32BufferAttribute(c, 3));
  return new THREE.LineSegments(geo, new THREE.LineBasicMaterial({ vertexColors: true }));
}

function keyName(e) {
  return e.key.length === 1 ? e.key.toLowerCase() : e.key;
}

window.addEventListener('keydown', (e) => {
  if (e.target.tagName === 'SELECT' || e.target.tagName === 'INPUT') return;
  const k = keyName(e);
  if (k === 'r') { restart(); return; }
  if (M && M.sketch.keys.some((b) => b.key === k)) e.preventDefault();
  pressed.add(k);
});
window.addEventListener('keyup', (e) => pressed.delete(keyName(e)));
window.addEventListener('blur', () => pressed.clear());

// The controls in use: the sliders' values, overridden by held keys; in compare mode the clip's.
function controls() {
  if (api.mode === 'compare') return M.compare.controls[Math.min(sim.k, M.compare.controls.length - 1)];
  const u = M.control_names.map((_, j) => Number($(`u${j}`).value));
  for (const b of M.sketch.keys) if (pressed.has(b.key)) u[b.control] = b.value;
  return u.map((x, j) => Math.min(M.control_high[j], Math.max(M.control_low[j], x)));
}

function forces() {
  const f = new Array(M.force_names.length).fill(0);
  const d = M.sketch.drag;
  if (api.mode === 'live' && d && drag.active && drag.target && emuDraw.points) {
    const tip = emuDraw.pt(d.points[drag.index]);
    const [ix, iz] = d.forces[drag.index];
    const gain = M.force_scale[ix] / (0.25 * M.length); // full force at a quarter length
    const clamp = (x, s) => Math.max(-s, Math.min(s, x));
    f[ix] = clamp(gain * (drag.target.x - tip.x), M.force_scale[ix]);
    f[iz] = clamp(gain * (drag.target.z - tip.z), M.force_scale[iz]);
  }
  api.forces = f;
  return f;
}

function buildControls() {
  const box = $('controls');
  box.innerHTML = '';
  M.control_names.forEach((name, j) => {
    const lo = M.control_low[j];
    const hi = M.control_high[j];
    const row = document.createElement('div');
    row.className = 'control';
    row.innerHTML = `<span>${name}</span><input id="u${j}" type="range" min="${lo}" max="${hi}" step="${(hi - lo) / 200}" value="${M.rest_controls[j]}"><output id="uo${j}"></output><div class="bar"><i id="ub${j}"></i></div>`;
    box.appendChild(row);
  });
  const keys = $('keys');
  keys.innerHTML = '';
  for (const b of M.sketch.keys) {
    const li = document.createElement('li');
    li.innerHTML = `<kbd>${b.key === ' ' ? 'space' : b.key}</kbd> ${b.label}`;
    keys.appendChild(li);
  }
  if (M.sketch.drag) {
    const li = document.createElement('li');
    li.textContent = 'drag a link with the mouse to push it';
    keys.appendChild(li);
  }
  $('dt').textContent = `${(M.dt_super * 1000).toFixed(0)} ms`;
}

function showControls(u) {
  u.forEach((x, j) => {
    const lo = M.control_low[j];
    const hi = M.control_high[j];
    const z = lo < 0 ? 0 : lo;
    const a = ((Math.min(x, z) - lo) / (hi - lo)) * 100;
    const b = ((Math.max(x, z) - lo) / (hi - lo)) * 100;
    const bar = $(`ub${j}`);
    bar.style.left = `${a}%`;
    bar.style.width = `${b - a}%`;
    $(`uo${j}`).textContent = x.toFixed(2);
  });
}

function buildWorld() {
  scene.remove(world);
  world.traverse((o) => { if (o.geometry) o.geometry.dispose(); });
  world = new THREE.Group();
  scene.add(world);
  const sk = M.sketch;
  const L = M.length;
  const p0 = M.start_points.flat();
  const c = new THREE.Vector3();
  for (let i = 0; i < p0.length / 3; i++) c.add(new THREE.Vector3(p0[3 * i], p0[3 * i + 1], p0[3 * i + 2]));
  c.divideScalar(p0.length / 3);
  let floor = null; // the ground's colours and height
  if (sk.water) {
    scene.background = new THREE.Color(0x0d3a5c);
    scene.fog = new THREE.Fog(0x0d3a5c, 4 * L, 14 * L);
    floor = { line: 0x3f6f8f, z: c.z - 3 * L };
    const surface = new THREE.Mesh(
      new THREE.PlaneGeometry(200, 200),
      new THREE.MeshBasicMaterial({ color: 0x6fb7e0, transparent: true, opacity: 0.2, side: THREE.DoubleSide }),
    );
    surface.position.set(c.x, c.y, c.z + 2.5 * L);
    world.add(surface);
  } else {
    scene.background = new THREE.Color(0x1b2129);
    scene.fog = sk.ground ? new THREE.Fog(0x1b2129, 6 * L + 4, 25 * L + 10) : null;
    if (sk.ground) floor = { line: 0x343c46, z: 0 };
  }
  ground = null;
  if (floor) {
    // beyond 70 % of the way through the fog a line is within 8 of 255 levels of the sky: left out
    const reach = scene.fog.near + 0.7 * (scene.fog.far - scene.fog.near);
    const far = GROUND_EVERY * Math.ceil(reach / GROUND_EVERY);
    ground = groundGrid(Math.ceil(scene.fog.near), far, floor.line, scene.background);
    ground.position.z = floor.z;
    world.add(ground);
  }
  if (sk.anchors) {
    for (const a of sk.anchors) {
      const m = new THREE.Mesh(new THREE.BoxGeometry(0.12 * L, 0.12 * L, 0.04 * L), new THREE.MeshStandardMaterial({ color: 0x7a8794 }));
      m.position.set(a[0], a[1], a[2] + 0.02 * L);
      world.add(m);
    }
  }
  dragLine = new THREE.Line(new THREE.BufferGeometry().setFromPoints([c, c]), new THREE.LineBasicMaterial({ color: 0xffd060 }));
  dragLine.visible = false;
  world.add(dragLine);
  if (emuDraw) { scene.remove(emuDraw.group); emuDraw.dispose(); }
  if (teacherDraw) { scene.remove(teacherDraw.group); teacherDraw.dispose(); }
  emuDraw = new Drawing(M, '#4f9be0');
  teacherDraw = new Drawing(M, '#e07a4f');
  scene.add(emuDraw.group, teacherDraw.group);
  // the camera: looking at the start from the side (the pendulum's plane faces the viewer)
  orbit.target.copy(c);
  const dist = (sk.water ? 2.2 : 2.5) * L + 1.5;
  camera.position.set(c.x + 0.35 * dist, c.y - dist, c.z + 0.45 * dist);
  orbit.update();
}

async function restart() {
  if (!M) return;
  const s = M.start.slice();
  sim = { s, k: 0, acc: 0, busy: true, prev: M.start_points.flat(), next: M.start_points.flat(), simTime: 0 };
  emuDraw.update(sim.prev);
  teacherDraw.update(M.compare.teacher_points[0].flat());
  await advance(true);
}

// One super step ahead: the drawing interpolates from sim.prev to sim.next.
async function advance(first = false) {
  sim.busy = true;
  const u = controls();
  const f = forces();
  showControls(u);
  const mySim = sim;
  const out = await emu.step(mySim.s, u, f);
  if (mySim !== sim) return; // restarted meanwhile
  if (!out.state.every(Number.isFinite)) {
    fail('the emulated state became non-finite: the rollout left what the emulator was trained on (press R)');
    sim.busy = true;
    return;
  }
  if (!first) {
    sim.prev = sim.next;
    sim.acc -= M.dt_super;
    sim.k += 1;
  }
  sim.next = out.points;
  sim.s = out.state;
  showEnvelope(out.envelope);
  if (api.mode === 'compare' && sim.k >= M.compare.controls.length) { restart(); return; }
  sim.busy = false;
}

// The training envelope: a warning while the emulated motion is outside what the emulator's
// data covered (its error there is larger than measured).
function showEnvelope(score) {
  api.envelope = score;
  const cell = $('envelope');
  if (score === null) {
    cell.textContent = '–';
    cell.className = '';
    return;
  }
  const out = score > 1;
  cell.textContent = out ? `outside (${score.toFixed(2)})` : `inside (${score.toFixed(2)})`;
  cell.className = out ? 'warn' : '';
  cell.title = out ? 'the motion has left what the emulator was trained and checked on: expect larger errors' : '';
}

const panelRight = () => $('panel').getBoundingClientRect().right + 8;
function placeLabels() {
  const x0 = api.mode === 'compare' ? Math.min(panelRight(), window.innerWidth / 2) : 0;
  $('labels').style.left = `${x0}px`;
}
window.addEventListener('resize', placeLabels);

let last = performance.now();
let fpsFrames = 0;
let fpsStart = last;
function resize() {
  const w = window.innerWidth;
  const h = window.innerHeight;
  renderer.setSize(w, h);
}
window.addEventListener('resize', resize);

function frame(now) {
  const dt = Math.min((now - last) / 1000, 0.1);
  last = now;
  api.frames += 1;
  fpsFrames += 1;
  if (now - fpsStart > 500) {
    api.fps = (fpsFrames * 1000) / (now - fpsStart);
    $('fps').textContent = `${api.fps.toFixed(0)} fps`;
    fpsFrames = 0;
    fpsStart = now;
    const ms = emu ? emu.stepMs() : NaN;
    api.stepMs = ms;
    $('step-ms').textContent = Number.isFinite(ms) ? `${ms.toFixed(3)} ms` : '–';
  }
  if (sim && emuDraw) {
    sim.acc += dt;
    if (sim.acc >= M.dt_super && !sim.busy) advance().catch(fail);
    const t = Math.min(sim.acc / M.dt_super, 1);
    emuDraw.update(lerp(sim.prev, sim.next, t));
    const clip = M.compare.teacher_points;
    const a = clip[Math.min(sim.k, clip.length - 1)].flat();
    const b = clip[Math.min(sim.k + 1, clip.length - 1)].flat();
    teacherDraw.update(lerp(a, b, t));
    sim.simTime = (sim.k + t) * M.dt_super;
    $('simtime').textContent = `${sim.simTime.toFixed(2)} s`;
    if (M.sketch.follow) {
      const c = emuDraw.centroid();
      const d = c.clone().sub(orbit.target).multiplyScalar(Math.min(1, 3 * dt));
      orbit.target.add(d);
      camera.position.add(d);
    }
    if (dragLine) {
      dragLine.visible = drag.active && !!drag.target;
      if (dragLine.visible) {
        dragLine.geometry.setFromPoints([emuDraw.pt(M.sketch.drag.points[drag.index]), drag.target]);
      }
    }
  }
  orbit.update();
  if (ground) {
    const e = GROUND_EVERY;
    ground.position.x = e * Math.round(camera.position.x / e);
    ground.position.y = e * Math.round(camera.position.y / e);
  }
  const w = window.innerWidth;
  const h = window.innerHeight;
  if (!emuDraw) {
    requestAnimationFrame(frame);
    return;
  }
  if (api.mode === 'compare') {
    // two views right of the panel: the emulator, then its teacher
    const x0 = Math.min(panelRight(), w / 2);
    const half = (w - x0) / 2;
    camera.aspect = half / h;
    camera.updateProjectionMatrix();
    renderer.setViewport(0, 0, w, h);
    renderer.setScissor(0, 0, w, h);
    renderer.setClearColor(scene.background);
    renderer.clear();
    for (const [x, showEmu] of [[x0, true], [x0 + half, false]]) {
      emuDraw.group.visible = showEmu;
      teacherDraw.group.visible = !showEmu;
      renderer.setViewport(x, 0, half, h);
      renderer.setScissor(x, 0, half, h);
      renderer.render(scene, camera);
    }
  } else {
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
    emuDraw.group.visible = true;
    teacherDraw.group.visible = false;
    renderer.setViewport(0, 0, w, h);
    renderer.setScissor(0, 0, w, h);
    renderer.render(scene, camera);
  }
  requestAnimationFrame(frame);
}

// dragging the pendulum's links (their tips) in the plane of the motion
const raycaster = new THREE.Raycaster();
function planePoint(e) {
  const r = renderer.domElement.getBoundingClientRect();
  const ndc = new THREE.Vector2(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  const hit = new THREE.Vector3();
  return raycaster.ray.intersectPlane(new THREE.Plane(new THREE.Vector3(0, 1, 0), 0), hit) ? hit : null;
}
renderer.domElement.addEventListener('pointerdown', (e) => {
  const d = M && M.sketch.drag;
  if (!d || api.mode !== 'live' || !emuDraw.points) return;
  const p = planePoint(e);
  if (!p) return;
  let best = -1;
  let bestD = 0.25 * M.length;
  d.points.forEach((i, k) => {
    const dist = emuDraw.pt(i).distanceTo(p);
    if (dist < bestD) { best = k; bestD = dist; }
  });
  if (best < 0) return;
  drag.active = true;
  drag.index = best;
  drag.target = p;
  orbit.enabled = false;
  renderer.domElement.setPointerCapture(e.pointerId);
});
renderer.domElement.addEventListener('pointermove', (e) => {
  if (drag.active) drag.target = planePoint(e) || drag.target;
});
const endDrag = () => { drag.active = false; drag.target = null; orbit.enabled = true; };
renderer.domElement.addEventListener('pointerup', endDrag);
renderer.domElement.addEventListener('pointercancel', endDrag);

async function loadModel(name, mode) {
  api.ready = false;
  document.body.dataset.ready = '0';
  const m = await (await fetch(`models/${name}.json`)).json();
  const e = await Emulator.load(m);
  M = m;
  emu = e;
  api.model = name;
  api.mode = mode;
  $('model').value = name;
  $('mode').value = mode;
  $('label-left').textContent = mode === 'compare' ? 'emulator (live, in this page)' : '';
  $("label-right").textContent = mode === "compare" ? `teacher (${m.compare.teacher})` : "";
  $('note').textContent = mode === 'compare'
    ? 'Both start from the same state under the same controls; the teacher clip was simulated beforehand.'
    : `Super steps of ${(m.dt_super * 1000).toFixed(0)} ms, interpolated linearly between them.`;
  buildControls();
  buildWorld();
  placeLabels();
  await restart();
  api.ready = true;
  document.body.dataset.ready = '1';
}

// ---- hooks for the tests (and the curious): run the page's emulator on given inputs ----------
api.load = (name, mode = 'live') => loadModel(name, mode);
api.rollout = async (s0, u, f) => {
  const states = [s0];
  let s = s0;
  for (let t = 0; t < u.length; t++) {
    s = (await emu.step(s, u[t], f[t])).state;
    states.push(s);
  }
  return states;
};
api.step = (s, u, f) => emu.step(s, u, f); // one super step: {state, points, envelope}
api.drawnPoints = () => Array.from(emuDraw.points);
// where key point i of the emulator is drawn, in CSS pixels of the page
api.screenOf = (i) => {
  const v = emuDraw.pt(i).project(camera);
  const r = renderer.domElement.getBoundingClientRect();
  return { x: r.left + ((v.x + 1) / 2) * r.width, y: r.top + ((1 - v.y) / 2) * r.height };
};
api.press = (key, down) => (down ? pressed.add(key) : pressed.delete(key));

async function main() {
  resize();
  const index = await (await fetch('models/index.json')).json();
  const sel = $('model');
  for (const n of index.models) {
    const o = document.createElement('option');
    o.value = n;
    o.textContent = n;
    sel.appendChild(o);
  }
  const name = index.models.includes(params.get('model')) ? params.get('model') : index.models[0];
  const mode = params.get('mode') === 'compare' ? 'compare' : 'live';
  sel.addEventListener('change', () => loadModel(sel.value, $('mode').value).catch(fail));
  $('mode').addEventListener('change', () => loadModel(sel.value, $('mode').value).catch(fail));
  $('reset').addEventListener('click', () => restart());
  requestAnimationFrame(frame);
  await loadModel(name, mode);
}

main().catch(fail);
