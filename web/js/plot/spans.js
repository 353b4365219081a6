// The outcome of "Get primitives" (thesis 3.4.5, fig. 3.27; a task as tracks of tasklets, 5.6 and fig. 5.5):
// one row per track of the task, each primitive drawn over the time it spans in the data set, the detected
// events that ended them as ticks. A rejected demonstration has no spans: its tracks' tasklets are drawn in
// order, and the tasklet the rejection names carries the reason.
//
// Deliberately its own small SVG drawing, not the task editor's timeline (web/js/timeline/): this one only
// shows a result and must not change when the editor does.
import { s, ticks, tickLabel } from "./svg.js";

const M = { left: 86, right: 12, top: 8, bottom: 26 };
const ROW = 34;
const TYPE_CLASS = { linear: "linear", "2d": "twod", force: "force", synchronized: "sync" };

const trackNames = (task) => task.tracks.map((tr) => tr.manipulator);

function frame(width, rows, row = ROW) {
  const height = M.top + rows * row + M.bottom;
  return s("svg", { class: "spans", width, height, viewBox: `0 0 ${width} ${height}`, role: "img" });
}

function rowLabels(svg, names, row = ROW) {
  names.forEach((name, r) => {
    const y = M.top + r * row;
    svg.append(s("rect", { class: "row", x: M.left, y, width: "100%", height: row - 4 }));
    svg.append(s("text", { class: "track", x: M.left - 8, y: y + row / 2 + 2, "text-anchor": "end", text: name }));
  });
}

/**
 * An accepted demonstration: ``demo`` as GET /api/demonstrations/{id} answers it (primitives with track,
 * tasklet, type, t_start, t_end; events with track, kind, t), ``task`` its task pattern, ``origin`` the data
 * set's time zero (s). Returns the SVG.
 */
export function drawAccepted(task, demo, { width = 900, origin = 0 } = {}) {
  const names = trackNames(task);
  const svg = frame(width, names.length);
  svg.dataset.demonstration = String(demo.id);
  rowLabels(svg, names);
  const prims = demo.primitives || [];
  const t0 = Math.min(...prims.map((p) => p.t_start));
  const t1 = Math.max(...prims.map((p) => p.t_end));
  const x1 = width - M.right;
  const X = (t) => M.left + ((t - t0) / Math.max(1e-9, t1 - t0)) * (x1 - M.left);
  const yEnd = M.top + names.length * ROW;
  const xt = ticks(t0 - origin, t1 - origin, Math.floor((x1 - M.left) / 80));
  for (const v of xt) {
    const x = X(v + origin);
    svg.append(s("line", { class: "grid", x1: x, x2: x, y1: M.top, y2: yEnd }));
    svg.append(s("text", { class: "tick", x, y: yEnd + 14, "text-anchor": "middle", text: tickLabel(v, xt) }));
  }
  svg.append(s("text", { class: "tick", x: x1, y: yEnd + 24, "text-anchor": "end", text: "t, s" }));
  const labels = Object.fromEntries(task.tracks.flatMap((tr) => tr.tasklets.map((k) => [k.id, k.label])));
  for (const p of prims) {
    const r = names.indexOf(p.track);
    if (r < 0) continue;
    const y = M.top + r * ROW;
    const x = X(p.t_start);
    const w = Math.max(2, X(p.t_end) - x);
    svg.append(s("g", { class: `span ${TYPE_CLASS[p.type] || ""}`,
      dataset: { tasklet: p.tasklet, track: p.track, tStart: String(p.t_start), tEnd: String(p.t_end) } },
    s("title", { text: `${p.tasklet} (${p.type}): ${labels[p.tasklet] || ""}\n` +
      `${(p.t_start - origin).toFixed(3)} s to ${(p.t_end - origin).toFixed(3)} s, ${(p.t_end - p.t_start).toFixed(3)} s` +
      (p.event ? `\nended by ${p.event.kind} at ${(p.event.t - origin).toFixed(3)} s` : "") }),
    s("rect", { x, y: y + 3, width: w, height: ROW - 10, rx: 3 }),
    w > 34 ? s("text", { x: x + 4, y: y + ROW / 2 + 2, text: p.tasklet }) : null));
  }
  for (const e of demo.events || []) {
    const r = names.indexOf(e.track);
    if (r < 0 || e.t < t0 || e.t > t1) continue;
    const y = M.top + r * ROW;
    svg.append(s("path", { class: "event", d: `M${X(e.t)},${y + ROW - 6} l-3,5 h6 z`, dataset: { kind: e.kind } },
      s("title", { text: `${e.kind} at ${(e.t - origin).toFixed(3)} s` })));
  }
  return svg;
}

/**
 * A rejected demonstration: the tasklets of ``task`` in their tracks' order (no times: nothing was
 * decomposed), the one ``rejection.field`` names in red with ``rejection.message``. Returns the SVG.
 */
export function drawRejected(task, rejection, { width = 900 } = {}) {
  const names = trackNames(task);
  const row = ROW + 10; // two lines in a block: the tasklet, and for the named one the reason
  const svg = frame(width, names.length, row);
  svg.classList.add("rejected");
  rowLabels(svg, names, row);
  const most = Math.max(...task.tracks.map((tr) => tr.tasklets.length));
  const cell = (width - M.right - M.left) / Math.max(1, most);
  task.tracks.forEach((tr, r) => {
    const y = M.top + r * row;
    tr.tasklets.forEach((k, i) => {
      const named = k.id === rejection.field;
      const x = M.left + i * cell;
      svg.append(s("g", { class: `span ordinal ${TYPE_CLASS[k.type] || ""}${named ? " rejected" : ""}`,
        dataset: { tasklet: k.id, track: tr.manipulator } },
      s("title", { text: `${k.id} (${k.type}): ${k.label}${named ? `\nrejected: ${rejection.message}` : ""}` }),
      s("rect", { x: x + 2, y: y + 3, width: cell - 4, height: row - 10, rx: 3 }),
      s("text", { x: x + 6, y: y + 16, text: named ? `✕ ${k.id}` : k.id }),
      named ? s("text", { class: "reason", x: x + 6, y: y + 29, text: rejection.details?.reason || "rejected" })
        : s("text", { class: "label", x: x + 6, y: y + 29, text: k.type })));
    });
  });
  svg.append(s("text", { class: "tick", x: M.left, y: M.top + names.length * row + 14,
    text: "tasklets in order: a rejected demonstration is not decomposed, so there are no times" }));
  return svg;
}
