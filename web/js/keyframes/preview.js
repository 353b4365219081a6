// The plan's preview in the 3-D cell (thesis 3.4.4; the planner's PlanOut): the arms posed at the preview joints
// of one preview time, each arm's tip path as a line, the samples where a check failed as red spheres; play,
// pause and a scrub over ``preview_times``. The cell (cell3d/scene.js) is the Cell view's own drawing: the same
// boxes and forward kinematics, so the preview shows what the live view will show when the trajectory runs.
//
// Arms the plan does not move stand where the gateway last measured them (the planner checks collisions
// against them there). Drawn only when something changed (a scrub, a play step, a resize): a still preview
// costs no frames.
import { nearestIndex } from "./model.js";

const PATH_COLOURS = [0x1565c0, 0x2e7d32, 0x6a1b9a, 0xef6c00, 0x00838f, 0xad1457];

export class Preview {
  /** ``stage``: the element the canvas goes in; ``geometry``: GET /api/cell/geometry. */
  constructor(stage, geometry, { CellScene, THREE }) {
    this.THREE = THREE;
    this.scene = new CellScene(stage, geometry);
    // Nearer the ports than the Cell view's overview: a key-frame trajectory moves tips by millimetres.
    this.scene.camera.position.lerp(this.scene.controls.target, 0.4);
    this.scene.controls.update();
    this.scene.controls.addEventListener("change", () => { this.dirty = true; });
    this.plan = null;
    this.index = 0;
    this.playing = false;
    this.listeners = new Set();
    this.dirty = true;
    this.resize = new ResizeObserver(() => { this.dirty = true; });
    this.resize.observe(stage);
    this.last = null;
    const frame = (now) => {
      if (this.playing) this.step(now);
      if (this.dirty) {
        this.scene.render();
        this.dirty = false;
      }
      this.raf = requestAnimationFrame(frame);
    };
    this.raf = requestAnimationFrame(frame);
  }

  /** Poses the arms a plan does not move: ``arms`` is the gateway's arm list (measured joints). */
  standStill(arms) {
    for (const a of arms) {
      const model = this.scene.arms.get(a.arm);
      if (model && !(this.plan && this.plan.arms.includes(a.arm))) model.update(a.measured_js, a.instrument?.measured_js ?? null);
    }
    this.dirty = true;
  }

  /** A plan to show (PlanOut), from its first preview time; its tip paths and failing samples drawn. */
  setPlan(plan) {
    const THREE = this.THREE;
    this.pause();
    this.plan = plan;
    const objects = [];
    plan.preview.forEach((p, k) => {
      if (!p.tip) return;
      const pts = p.tip.map((v) => new THREE.Vector3(...v));
      objects.push(new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts),
        new THREE.LineBasicMaterial({ color: PATH_COLOURS[k % PATH_COLOURS.length] })));
    });
    this.failing = [];
    for (const v of plan.violations) {
      const p = plan.preview.find((a) => a.arm === v.arm);
      const i = nearestIndex(plan.preview_times, v.time);
      this.failing.push({ arm: v.arm, time: plan.preview_times[i], check: v.check });
      if (!p?.tip) continue;
      const sphere = new THREE.Mesh(new THREE.SphereGeometry(0.004, 14, 10), new THREE.MeshBasicMaterial({ color: 0xd32f2f }));
      sphere.position.set(...p.tip[i]);
      objects.push(sphere);
    }
    this.scene.setOverlay(objects);
    this.show(0);
  }

  /** Poses every planned arm at preview sample ``index``. */
  show(index) {
    if (!this.plan) return;
    const n = this.plan.preview_times.length;
    this.index = Math.min(Math.max(Math.round(index), 0), n - 1);
    for (const p of this.plan.preview) {
      const model = this.scene.arms.get(p.arm);
      if (model) model.update(p.joints[this.index], p.instrument ? p.instrument[this.index] : null);
    }
    this.dirty = true;
    for (const listener of this.listeners) listener(this.time(), this.index);
  }

  time() {
    return this.plan ? this.plan.preview_times[this.index] : null;
  }

  /** The joints each planned arm is drawn with now: {arm: {q, instrument}}. */
  drawn() {
    const out = {};
    for (const p of this.plan?.preview ?? []) {
      const model = this.scene.arms.get(p.arm);
      if (model) out[p.arm] = { q: model.q, instrument: model.instrument };
    }
    return out;
  }

  play() {
    if (!this.plan) return;
    if (this.index >= this.plan.preview_times.length - 1) this.show(0);
    this.playing = true;
    this.last = null;
  }

  pause() {
    this.playing = false;
  }

  /** One play step: the preview time advanced by the wall time since the last frame (real speed). */
  step(now) {
    if (this.last === null) {
      this.last = now;
      this.start = this.time();
      this.startAt = now;
      return;
    }
    const t = this.start + (now - this.startAt) / 1000;
    const times = this.plan.preview_times;
    if (t >= times[times.length - 1]) {
      this.show(times.length - 1);
      this.pause();
    } else {
      this.show(nearestIndex(times, t));
    }
    for (const listener of this.listeners) listener(this.time(), this.index, this.playing);
  }

  onChange(listener) {
    this.listeners.add(listener);
    return () => this.listeners.delete(listener);
  }

  dispose() {
    cancelAnimationFrame(this.raf);
    this.resize.disconnect();
    this.scene.dispose();
  }
}
