// Where each tasklet of a task sits on the timeline (thesis fig. 5.5): x from an earliest schedule of the
// task's own order constraints, y from its track.
//
// A task pattern has no durations: its time is the order of eq. 5.4 (core/tasks.py, "Time"). The editor draws
// that order as a schedule: every tasklet lasts its drawn width (1 unit unless resized; the width is the
// editor's, not the service's), a tasklet starts after its predecessor on the track ended, a precedence
// relation a < b starts b after a ended, a synchronization a = b and a synchronized tasklet's binding to its
// partner give both the same start and end, a synced event ends its tasklet with the one it names. The
// earliest times meeting all of these (longest paths over difference constraints) put related tasklets where
// the relation says, so the drawing shows what the validator reasons on. Constraints that cannot hold (a
// precedence cycle, which the validator reports) are dropped and only the tracks' own order is drawn.
//
// With ``spans`` (a demonstration's primitives: {tasklet, t_start, t_end} in s) x is their time instead.

export const GEOMETRY = {
  unit: 118, // px per unit of width
  gap: 0.26, // units between consecutive tasklets: where the delimiting event is drawn
  header: 168, // px of the track headers
  row: 66, // px per track
  block: 34, // px height of a tasklet
  top: 26, // px above the first track (the axis)
  pad: 90, // px right of the last tasklet
  minWidth: 0.45, // units
};

/** ``{tasklets: Map id -> {k, i, x0, x1, y, w}, tracks: [{y}], width, height, cyclic}`` in px. */
export function layoutTask(task, { widths = {}, spans = null, geometry = GEOMETRY } = {}) {
  const g = geometry;
  const times = spans ? spanTimes(task, spans) : scheduleTimes(task, widths, g);
  const scale = spans ? times.scale : g.unit;
  const tasklets = new Map();
  let maxX = 0;
  task.tracks.forEach((track, k) => {
    track.tasklets.forEach((t, i) => {
      const tt = times.at.get(t.id);
      if (!tt) return;
      const x0 = g.header + tt[0] * scale;
      const x1 = g.header + tt[1] * scale;
      maxX = Math.max(maxX, x1);
      tasklets.set(t.id, { k, i, x0, x1, y: g.top + k * g.row + (g.row - g.block) / 2, w: widths[t.id] ?? 1 });
    });
  });
  const tracks = task.tracks.map((_, k) => ({ y: g.top + k * g.row }));
  return {
    tasklets,
    tracks,
    width: Math.max(maxX + g.pad, g.header + 6 * g.unit),
    height: g.top + Math.max(task.tracks.length, 1) * g.row + 8,
    cyclic: times.cyclic,
    scale,
    origin: times.origin ?? 0,
    geometry: g,
  };
}

function scheduleTimes(task, widths, g) {
  const all = constraints(task, widths, g, true);
  let x = longestPaths(all.n, all.edges);
  let cyclic = false;
  if (!x) {
    cyclic = true;
    const own = constraints(task, widths, g, false);
    x = longestPaths(own.n, own.edges);
  }
  const at = new Map();
  all.ids.forEach((id, n) => at.set(id, [x[2 * n], x[2 * n + 1]]));
  return { at, cyclic };
}

/** Difference constraints x[v] >= x[u] + c over every tasklet's start (2n) and end (2n + 1). */
function constraints(task, widths, g, withRelations) {
  const ids = [];
  const node = new Map();
  const trackOf = new Map();
  task.tracks.forEach((track, k) => track.tasklets.forEach((t) => {
    if (node.has(t.id)) return; // a duplicated id: the validator reports it, the drawing skips it
    node.set(t.id, ids.length);
    trackOf.set(t.id, k);
    ids.push(t.id);
  }));
  const edges = [];
  const start = (id) => 2 * node.get(id);
  const end = (id) => 2 * node.get(id) + 1;
  const equal = (a, b) => edges.push([a, b, 0], [b, a, 0]);
  const other = (id, k) => node.has(id) && trackOf.get(id) !== k;
  task.tracks.forEach((track, k) => {
    let prev = null;
    for (const t of track.tasklets) {
      if (trackOf.get(t.id) !== k || ids[node.get(t.id)] !== t.id) continue;
      edges.push([start(t.id), end(t.id), Math.max(widths[t.id] ?? 1, g.minWidth)]);
      if (prev !== null) edges.push([end(prev), start(t.id), g.gap]);
      prev = t.id;
      if (!withRelations) continue;
      if (t.type === "synchronized" && t.partner && other(t.partner, k)) {
        equal(start(t.id), start(t.partner));
        equal(end(t.id), end(t.partner));
      }
      if (t.event?.type === "synced" && t.event.ref && other(t.event.ref, k)) equal(end(t.id), end(t.event.ref));
    }
  });
  if (withRelations) {
    for (const r of task.relations) {
      if (!node.has(r.source) || !node.has(r.target) || trackOf.get(r.source) === trackOf.get(r.target)) continue;
      if (r.type === "precedence") edges.push([end(r.source), start(r.target), g.gap]);
      else if (r.type === "synchronization") {
        equal(start(r.source), start(r.target));
        equal(end(r.source), end(r.target));
      }
    }
  }
  return { n: 2 * ids.length, edges, ids };
}

/** Earliest times from 0 (Bellman-Ford on the longest path); null where a positive cycle makes none exist. */
function longestPaths(n, edges) {
  const x = new Array(n).fill(0);
  for (let round = 0; round <= n; round++) {
    let changed = false;
    for (const [u, v, c] of edges) {
      if (x[u] + c > x[v] + 1e-9) {
        x[v] = x[u] + c;
        changed = true;
      }
    }
    if (!changed) return x;
  }
  return null;
}

function spanTimes(task, spans) {
  const at = new Map();
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of spans) {
    if (!Number.isFinite(s.t_start) || !Number.isFinite(s.t_end)) continue;
    lo = Math.min(lo, s.t_start);
    hi = Math.max(hi, s.t_end);
  }
  if (!Number.isFinite(lo)) return { at, cyclic: false, scale: 1, origin: 0 };
  const scale = Math.max(8, Math.min(400, 900 / Math.max(hi - lo, 1e-6))); // px per s: the whole span in ~900 px
  for (const s of spans) if (Number.isFinite(s.t_start)) at.set(s.tasklet, [s.t_start - lo, s.t_end - lo]);
  return { at, cyclic: false, scale, origin: lo };
}

/** Track index under y (px), or null. */
export function trackAt(layout, y) {
  const g = layout.geometry;
  const k = Math.floor((y - g.top) / g.row);
  return k >= 0 && k < layout.tracks.length ? k : null;
}

/** The index a tasklet dropped at x (px) on track k takes, among the track's tasklets other than ``except``. */
export function indexAt(task, layout, k, x, except = null) {
  let index = 0;
  for (const t of task.tracks[k].tasklets) {
    if (t.id === except) continue;
    const at = layout.tasklets.get(t.id);
    if (at && (at.x0 + at.x1) / 2 < x) index++;
  }
  return index;
}
