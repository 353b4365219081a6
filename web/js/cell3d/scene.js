// The 3-D cell in three.js (thesis 3.4.3, the simulation environment): every arm drawn as the collision
// model's boxes (thesis 3.2) moved by the page's forward kinematics (kinematics.js), the instruments through
// their ports, the tissue, the thread, the masters; faulted arms and colliding parts highlighted; preset views.
//
// Coordinates are the basis frame 0 (thesis 3.3.3: y up, origin at the bottom of the operating table), which
// is three.js' own convention, so no axis is swapped. Every moving part is a Group whose matrix is set from a
// frame each drawn frame (matrixAutoUpdate off): the part's box sits in its own frame as the Python model has it.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { chainOf, frames, turnAboutY } from "./kinematics.js";

const COLOURS = {
  link: 0xb8c2cc,
  base: 0x6f7b86,
  adapter: 0x4d6a85,
  shaft: 0x9aa4ad,
  wrist: 0x56616b,
  jaw: 0x2c3e50,
  fault: 0xd32f2f,
  collision: 0xff8f00,
  port: 0x1f5f99,
  tissue: 0xe8a0a0,
  thread: 0x1b5e20,
  master: 0x7e57c2,
};

/** Sets a Group's matrix from a frame {x, y, z, p} (three.js stores column-major; set() takes rows). */
function place(obj, f) {
  obj.matrix.set(
    f.x[0], f.y[0], f.z[0], f.p[0],
    f.x[1], f.y[1], f.z[1], f.p[1],
    f.x[2], f.y[2], f.z[2], f.p[2],
    0, 0, 0, 1,
  );
  obj.matrixWorldNeedsUpdate = true;
}

function rowsMatrix(T) {
  const m = new THREE.Matrix4();
  m.set(...T[0], ...T[1], ...T[2], ...T[3]);
  return m;
}

function boxMesh(lo, hi, colour, opacity = 1) {
  const size = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
  const geometry = new THREE.BoxGeometry(...size);
  const material = new THREE.MeshLambertMaterial({ color: colour, transparent: opacity < 1, opacity });
  const mesh = new THREE.Mesh(geometry, material);
  mesh.position.set((hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, (hi[2] + lo[2]) / 2);
  const edges = new THREE.LineSegments(new THREE.EdgesGeometry(geometry), new THREE.LineBasicMaterial({ color: 0x38434d }));
  mesh.add(edges);
  mesh.userData.baseColour = colour;
  return mesh;
}

function label(text, colour = "#1d2328") {
  const canvas = document.createElement("canvas");
  canvas.width = 256;
  canvas.height = 64;
  const g = canvas.getContext("2d");
  g.font = "bold 34px system-ui, sans-serif";
  g.fillStyle = "rgba(255,255,255,0.85)";
  const w = Math.min(256, g.measureText(text).width + 20);
  g.fillRect(0, 8, w, 48);
  g.fillStyle = colour;
  g.fillText(text, 10, 44);
  const sprite = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(canvas), depthTest: false }));
  sprite.scale.set(0.24, 0.06, 1);
  sprite.center.set(0, 0.5);
  sprite.renderOrder = 10;
  return sprite;
}

// Box faces as corner indices (corner k has x = hi if k & 1, y = hi if k & 2, z = hi if k & 4), each with its
// outward normal axis; and the 12 edges.
const FACES = [
  [[0, 2, 6, 4], [-1, 0, 0]], [[1, 5, 7, 3], [1, 0, 0]],
  [[0, 4, 5, 1], [0, -1, 0]], [[2, 3, 7, 6], [0, 1, 0]],
  [[0, 1, 3, 2], [0, 0, -1]], [[4, 6, 7, 5], [0, 0, 1]],
];
const EDGES = [[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]];
// The light the faces are shaded by (a direction in frame 0, from above and in front), and the ambient share.
const LIGHT = new THREE.Vector3(0.35, 0.85, 0.4).normalize();
const AMBIENT = 0.5;

function corners(lo, hi) {
  return Array.from({ length: 8 }, (_, k) => [k & 1 ? hi[0] : lo[0], k & 2 ? hi[1] : lo[1], k & 4 ? hi[2] : lo[2]]);
}

/**
 * One arm: a Group per frame (0..6, W; its matrix is the frame from the kinematics) and all its boxes in one
 * mesh and one set of edges whose vertices are moved through those matrices on every state: two draw calls
 * per arm instead of two per box, which is what keeps a software renderer (SwiftShader) at its frame rate.
 * The faces are shaded on the CPU against one light, so the material is the cheapest (unlit, vertex colours).
 */
class ArmModel {
  constructor(arm, root) {
    this.arm = arm;
    this.chain = chainOf(arm);
    this.q = null;
    this.instrument = arm.instrument ? [0, 0, 0, 0] : null;
    this.frames = null;
    this.groups = [];
    const n = arm.instrument ? 8 : 7;
    for (let i = 0; i < n; i++) {
      const g = new THREE.Group();
      g.matrixAutoUpdate = false;
      root.add(g);
      this.groups.push(g);
    }
    // Boxes: {name, group (frame index, or "finger0" / "finger1"), corners, colour, solid}.
    this.boxes = arm.parts.map((part) => ({
      name: part.name,
      frame: part.frame,
      corners: corners(part.lo, part.hi),
      base: part.name === "base" ? COLOURS.base : COLOURS[part.name] ?? COLOURS.link,
      // The wrist box covers the jaws at every yaw (thesis 3.2): drawn as edges only, so the jaws show.
      solid: part.name !== "wrist",
    }));
    if (arm.instrument) {
      // The jaws: two fingers of jaw_length about y_W at yaw +- jaw / 2 (shared.kinematics.trocar).
      this.fingerGroups = [0, 1].map(() => {
        const g = new THREE.Group();
        g.matrixAutoUpdate = false;
        root.add(g);
        return g;
      });
      const len = Math.max(arm.instrument.jaw_length, 0.002);
      for (const k of [0, 1]) {
        this.boxes.push({ name: `finger${k}`, frame: `finger${k}`, corners: corners([0, -0.0015, -0.0008], [len, 0.0015, 0.0008]), base: COLOURS.jaw, solid: true });
      }
    }
    const solid = this.boxes.filter((b) => b.solid);
    const positions = new Float32Array(solid.length * 24 * 3);
    this.colours = new Float32Array(solid.length * 24 * 3);
    const index = [];
    for (let b = 0; b < solid.length; b++) {
      for (let f = 0; f < 6; f++) {
        const v = b * 24 + f * 4;
        index.push(v, v + 1, v + 2, v, v + 2, v + 3);
      }
    }
    this.mesh = new THREE.Mesh(new THREE.BufferGeometry(), new THREE.MeshBasicMaterial({ vertexColors: true }));
    this.mesh.geometry.setAttribute("position", new THREE.BufferAttribute(positions, 3));
    this.mesh.geometry.setAttribute("color", new THREE.BufferAttribute(this.colours, 3));
    this.mesh.geometry.setIndex(index);
    this.mesh.frustumCulled = false;
    this.lines = new THREE.LineSegments(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: 0x38434d }));
    this.lines.geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(this.boxes.length * 24 * 3), 3));
    this.lines.frustumCulled = false;
    this.solid = solid;
    root.add(this.mesh, this.lines);
    this.tipMarker = null;
    if (arm.instrument) {
      this.tipMarker = new THREE.Mesh(new THREE.SphereGeometry(0.003, 10, 6), new THREE.MeshBasicMaterial({ color: 0xc62828 }));
      this.tipMarker.matrixAutoUpdate = false;
      root.add(this.tipMarker);
    }
    this.label = label(arm.name);
    root.add(this.label);
    this.fault = false;
    this.hits = new Set();
    this.colourOf = new Map(this.boxes.map((b) => [b.name, b.base]));
  }

  matrixOf(frame) {
    return typeof frame === "number" ? this.groups[frame].matrix : this.fingerGroups[Number(frame.slice(-1))].matrix;
  }

  /** Move the model to the joints ``q`` (6) and ``instrument`` (roll, wrist, yaw, jaw). */
  update(q, instrument) {
    if (!q || q.length < 6) return;
    this.q = q.slice(0, 6);
    if (instrument && this.instrument) this.instrument = instrument.slice(0, 4);
    this.frames = frames(this.chain, this.q, this.instrument);
    this.frames.forEach((f, i) => place(this.groups[i], f));
    if (this.instrument) {
      const W = this.frames[7];
      const [, , yaw, jaw] = this.instrument;
      place(this.fingerGroups[0], turnAboutY(W, yaw + jaw / 2));
      place(this.fingerGroups[1], turnAboutY(W, yaw - jaw / 2));
      place(this.tipMarker, W);
    }
    this.rebuild();
    const b = this.frames[2].p;
    this.label.position.set(b[0] + 0.02, b[1] + 0.08, b[2]);
  }

  /** The boxes' vertices in frame 0 through their frames' matrices, and their shaded colours. */
  rebuild() {
    const pos = this.mesh.geometry.attributes.position.array;
    const lines = this.lines.geometry.attributes.position.array;
    const v = new THREE.Vector3();
    const n = new THREE.Vector3();
    const c = new THREE.Color();
    const world = [];
    let s = 0;
    let e = 0;
    for (const box of this.boxes) {
      const m = this.matrixOf(box.frame);
      for (let k = 0; k < 8; k++) world[k] = v.set(...box.corners[k]).applyMatrix4(m).toArray();
      for (const [a, b] of EDGES) {
        lines.set(world[a], e);
        lines.set(world[b], e + 3);
        e += 6;
      }
      if (!box.solid) continue;
      c.setHex(this.colourOf.get(box.name));
      for (const [face, normal] of FACES) {
        const shade = AMBIENT + (1 - AMBIENT) * Math.max(0, n.set(...normal).transformDirection(m).dot(LIGHT));
        for (const k of face) {
          pos.set(world[k], s);
          this.colours[s] = c.r * shade;
          this.colours[s + 1] = c.g * shade;
          this.colours[s + 2] = c.b * shade;
          s += 3;
        }
      }
    }
    this.mesh.geometry.attributes.position.needsUpdate = true;
    this.mesh.geometry.attributes.color.needsUpdate = true;
    this.lines.geometry.attributes.position.needsUpdate = true;
  }

  /** Colours: the whole arm red while it is in FAULT, colliding parts amber. */
  highlight(fault, hits) {
    if (fault === this.fault && sameSet(hits, this.hits)) return;
    this.fault = fault;
    this.hits = hits;
    for (const box of this.boxes) {
      const hit = hits.has(`${this.arm.name}/${box.name}`);
      this.colourOf.set(box.name, hit ? COLOURS.collision : fault ? COLOURS.fault : box.base);
    }
    if (this.frames) this.rebuild();
  }
}

function sameSet(a, b) {
  if (a.size !== b.size) return false;
  for (const v of a) if (!b.has(v)) return false;
  return true;
}

export class CellScene {
  constructor(container, geometry) {
    this.container = container;
    this.geometry = geometry;
    this.renderer = new THREE.WebGLRenderer({ antialias: false, powerPreference: "high-performance" });
    this.renderer.setPixelRatio(1);
    this.renderer.setClearColor(0xeef1f4);
    container.append(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.005, 20);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = false;
    // Any drag or wheel of the user's ends an endoscope view that follows the camera arm.
    this.controls.addEventListener("start", () => { this.follow = null; });
    this.follow = null;
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a939b, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.2);
    sun.position.set(1, 3, 2);
    this.scene.add(sun);
    const grid = new THREE.GridHelper(3, 30, 0x9aa4ad, 0xd0d5da);
    this.scene.add(grid);
    this.scene.add(new THREE.AxesHelper(0.15));
    this.world = new THREE.Group();
    this.scene.add(this.world);
    this.arms = new Map(geometry.arms.map((a) => [a.name, new ArmModel(a, this.world)]));
    this.overlay = new THREE.Group();
    this.scene.add(this.overlay);
    this.addPorts();
    this.addTissue();
    this.addMasters();
    this.target = this.centre();
    this.preset("overview");
    this.resize();
    this.observer = new ResizeObserver(() => this.resize());
    this.observer.observe(container);
  }

  /** The middle of the ports (where the work is), or the tissue point, or the origin. */
  centre() {
    const ports = this.geometry.ports;
    if (ports.length) {
      const c = [0, 1, 2].map((k) => ports.reduce((s, p) => s + p.position[k], 0) / ports.length);
      return new THREE.Vector3(c[0], c[1] - 0.08, c[2]);
    }
    const t = this.geometry.tissue?.point ?? [0, 1, 0];
    return new THREE.Vector3(...t);
  }

  addPorts() {
    for (const port of this.geometry.ports) {
      const ring = new THREE.Mesh(
        new THREE.TorusGeometry(Math.max(port.tolerance, 0.006), 0.0015, 8, 24),
        new THREE.MeshBasicMaterial({ color: COLOURS.port }),
      );
      ring.position.set(...port.position);
      ring.rotation.x = Math.PI / 2;
      this.world.add(ring);
    }
  }

  addTissue() {
    const t = this.geometry.tissue;
    if (t) {
      const n = new THREE.Vector3(...t.normal).normalize();
      const patch = new THREE.Mesh(
        new THREE.PlaneGeometry(0.3, 0.3),
        new THREE.MeshLambertMaterial({ color: COLOURS.tissue, side: THREE.DoubleSide, transparent: true, opacity: 0.85 }),
      );
      patch.position.set(...t.point);
      patch.quaternion.setFromUnitVectors(new THREE.Vector3(0, 0, 1), n);
      this.world.add(patch);
    }
    const th = this.geometry.thread;
    if (th) {
      this.threadLine = new THREE.Line(
        new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(...th.anchor), new THREE.Vector3(...th.free_end)]),
        new THREE.LineBasicMaterial({ color: COLOURS.thread }),
      );
      this.world.add(this.threadLine);
    }
  }

  /** The thread as the simulated world has it now: its particles (a rope) or its two ends (a string), m. */
  setThread(points) {
    if (!this.threadLine || points.length < 2) return;
    this.threadLine.geometry.dispose();
    this.threadLine.geometry = new THREE.BufferGeometry().setFromPoints(points.map((p) => new THREE.Vector3(...p)));
  }

  /** The thread's points as drawn, read back from three.js (for tests). */
  drawnThread() {
    const a = this.threadLine?.geometry.getAttribute("position");
    if (!a) return [];
    const out = [];
    for (let i = 0; i < a.count; i++) out.push([a.getX(i), a.getY(i), a.getZ(i)]);
    return out;
  }

  addMasters() {
    // The PHANToM masters at their mount frames P (thesis 2.4): the base and the stylus at its home posture
    // (along z_P). The page gets no master joints (the haptics service does not publish any yet).
    for (const m of this.geometry.masters) {
      const g = new THREE.Group();
      g.matrixAutoUpdate = false;
      g.matrix.copy(rowsMatrix(m.T_0_P));
      g.add(boxMesh([-0.03, -0.03, -0.03], [0.03, 0.03, 0.0], COLOURS.master, 0.6));
      g.add(boxMesh([-0.004, -0.004, 0.0], [0.004, 0.004, 0.09], COLOURS.master));
      const l = label(`master ${m.name}`, "#4a2c8a");
      l.position.set(0.03, 0.0, 0.0);
      g.add(l);
      this.world.add(g);
    }
  }

  /** Preset views: overview, top, side, endoscope (from the camera arm's tip along its shaft, following it). */
  preset(name) {
    const c = this.target;
    this.follow = null;
    if (name === "endoscope") {
      const cam = [...this.arms.values()].find((a) => a.arm.role === "camera" && a.arm.instrument);
      if (!cam) return false;
      this.follow = cam;
      this.placeEndoscope();
      return true;
    }
    this.camera.up.set(0, 1, 0);
    const at = {
      overview: [c.x + 2.0, c.y + 1.2, c.z + 2.3],
      top: [c.x, c.y + 3.0, c.z + 0.001],
      side: [c.x + 3.0, c.y + 0.35, c.z],
    }[name] ?? [c.x + 2.0, c.y + 1.2, c.z + 2.3];
    // Aim between the ports and the ceiling mounts, so that whole arms are in the picture.
    const aim = c.clone();
    if (name !== "top") aim.y += 0.35;
    this.camera.position.set(...at);
    this.controls.target.copy(aim);
    this.controls.update();
    return true;
  }

  placeEndoscope() {
    const arm = this.follow;
    if (!arm?.frames) return;
    const W = arm.frames[7];
    const F = arm.frames[6];
    const dir = new THREE.Vector3(...F.z); // the shaft: the optics look along it
    const eye = new THREE.Vector3(...W.p);
    this.camera.position.copy(eye);
    this.camera.up.set(...F.x);
    this.controls.target.copy(eye.clone().addScaledVector(dir, 0.08));
    this.camera.lookAt(this.controls.target);
  }

  resize() {
    const w = Math.max(this.container.clientWidth, 100);
    const h = Math.max(this.container.clientHeight, 100);
    this.renderer.setSize(w, h, true);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  /** Trajectory lines and event spheres (trajectories.js builds them); replaces what was shown. */
  setOverlay(objects) {
    for (const child of [...this.overlay.children]) {
      this.overlay.remove(child);
      child.traverse?.((o) => { o.geometry?.dispose(); o.material?.dispose?.(); });
    }
    for (const o of objects) this.overlay.add(o);
  }

  render() {
    if (this.follow) this.placeEndoscope();
    this.renderer.render(this.scene, this.camera);
  }

  /** Where the view draws frame ``i`` of ``arm`` (three.js' world matrix, m): what a test compares. */
  drawnOrigin(arm, i) {
    const g = this.arms.get(arm)?.groups[i];
    if (!g) return null;
    g.updateWorldMatrix(true, false);
    const v = new THREE.Vector3().setFromMatrixPosition(g.matrixWorld);
    return [v.x, v.y, v.z];
  }

  dispose() {
    this.observer.disconnect();
    this.controls.dispose();
    this.setOverlay([]);
    this.scene.traverse((o) => { o.geometry?.dispose(); o.material?.map?.dispose(); o.material?.dispose?.(); });
    this.renderer.dispose();
    this.renderer.domElement.remove();
  }
}

export { THREE };
