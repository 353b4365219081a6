// A recorded data set in the 3-D cell (thesis 5.7, fig. 5.7): each arm's tip trajectory (its
// arm.<arm>.measured_cp stream, tip_x/y/z) as a line, and the events the demonstration analysis detected on it
// as coloured spheres.
//
// Events are not stored with a data set: they come from a demonstration, the outcome of submitting the data
// set for a task (POST /api/skill_learning/demonstrations, "Get primitives"); GET .../demonstrations/<id>
// answers its events (kind, t, track) and its primitives, whose ``stream`` names the arm of each track. Each
// event's sphere sits on the tip sample at the event's time, read from the store (the first sample at or
// after t; an event's t is a sample time of its track).
import { get } from "../api.js";

export const ARM_COLOURS = ["#1565c0", "#2e7d32", "#6a1b9a", "#ef6c00", "#00838f", "#ad1457"];
// The delimiting events of thesis 5.6 / 5.7.1 (services/skill_learning/core/tasks.py EventType).
export const EVENT_COLOURS = {
  movement_cluster: "#5e35b1",
  gripper_closed: "#2e7d32",
  gripper_opened: "#00897b",
  turning_point: "#f9a825",
  force_threshold: "#d32f2f",
  synced: "#8d6e63",
};
const OTHER_EVENT = "#455a64";
const MAX_POINTS = 4000;

export const datasets = () => get("/api/skill_learning/datasets?limit=200");

/** Lines of every measured_cp stream of data set ``id``: {objects, lines: [{arm, stream, points}], dataset}. */
export async function loadTrajectories(id) {
  // three.js only once a data set is drawn: this module is loaded with the view's title, before any drawing.
  const THREE = await import("three");
  const ds = await get(`/api/skill_learning/datasets/${encodeURIComponent(id)}`);
  const streams = ds.streams.filter((s) => /^arm\.[^.]+\.measured_cp$/.test(s.key) && s.count > 0);
  const lines = [];
  const objects = [];
  let k = 0;
  for (const s of streams) {
    const body = await get(`/api/skill_learning/datasets/${ds.id}/samples/${encodeURIComponent(s.key)}?max_points=${MAX_POINTS}&limit=${MAX_POINTS}`);
    const ix = ["tip_x", "tip_y", "tip_z"].map((c) => body.columns.indexOf(c));
    if (ix.some((i) => i < 0)) continue;
    const pts = body.values.map((v) => new THREE.Vector3(v[ix[0]], v[ix[1]], v[ix[2]]));
    const colour = ARM_COLOURS[k++ % ARM_COLOURS.length];
    const line = new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({ color: colour }));
    objects.push(line);
    lines.push({ arm: s.key.split(".")[1], stream: s.key, points: pts.length, total: body.total, colour });
  }
  return { dataset: ds, lines, objects };
}

/** Spheres of a demonstration's events: {objects, events: [{kind, t, track, position}], demonstration}. */
export async function loadEvents(demonstrationId, datasetId) {
  const THREE = await import("three");
  const demo = await get(`/api/skill_learning/demonstrations/${encodeURIComponent(demonstrationId)}`);
  if (Number(demo.dataset_id) !== Number(datasetId)) {
    throw new Error(`demonstration ${demo.id} is of data set ${demo.dataset_id}, not of ${datasetId}`);
  }
  if (demo.status !== "accepted") {
    const reason = demo.rejection?.message ?? demo.status;
    throw new Error(`demonstration ${demo.id} was rejected (${reason}): it has no events`);
  }
  const streamOf = {};
  for (const p of demo.primitives ?? []) if (p.track && p.stream) streamOf[p.track] = p.stream;
  const objects = [];
  const events = [];
  for (const e of demo.events ?? []) {
    const stream = streamOf[e.track];
    if (!stream) continue;
    const body = await get(`/api/skill_learning/datasets/${demo.dataset_id}/samples/${encodeURIComponent(stream)}?t0=${e.t}&limit=1`);
    if (!body.values.length) continue;
    const ix = ["tip_x", "tip_y", "tip_z"].map((c) => body.columns.indexOf(c));
    const position = ix.map((i) => body.values[0][i]);
    const colour = EVENT_COLOURS[e.kind] ?? OTHER_EVENT;
    const sphere = new THREE.Mesh(new THREE.SphereGeometry(0.0025, 14, 10), new THREE.MeshBasicMaterial({ color: colour }));
    sphere.position.set(...position);
    objects.push(sphere);
    events.push({ kind: e.kind, t: e.t, track: e.track, position, colour });
  }
  return { demonstration: demo, events, objects };
}
