// What can be plotted of a stream (shared/store/streams.py names the columns) and the derived quantities:
// velocities by central differences, the norms of vectors. Pure functions on arrays: no DOM, no requests.

const kind = (key) => key.split(".").pop();

/**
 * The plots a stream offers: {id, label, unit, columns, derive}. ``derive`` is "value", "velocity" (d/dt of
 * each column) and ``norm`` adds |v| of the columns (a tip speed, a force magnitude).
 */
export function plotsOf(stream) {
  const cols = stream.columns;
  const pick = (prefix) => cols.filter((c) => c.startsWith(prefix));
  const out = [];
  switch (kind(stream.key)) {
    case "measured_js":
      out.push({ id: "joints", label: "measured joints", unit: "rad, m", columns: pick("measured_"), derive: "value" });
      out.push({ id: "setpoints", label: "joint setpoints", unit: "rad, m", columns: pick("setpoint_"), derive: "value" });
      out.push({ id: "joint-velocities", label: "joint velocities", unit: "rad/s, m/s", columns: pick("measured_"), derive: "velocity" });
      if (pick("instrument_").length || cols.includes("jaw")) {
        out.push({ id: "instrument", label: "instrument joints and jaw", unit: "rad",
          columns: [...pick("instrument_"), ...cols.filter((c) => c === "jaw")], derive: "value" });
      }
      break;
    case "measured_cp":
      out.push({ id: "tip", label: "tip position", unit: "m", columns: ["tip_x", "tip_y", "tip_z"], derive: "value" });
      out.push({ id: "tip-velocity", label: "tip velocity", unit: "m/s", columns: ["tip_x", "tip_y", "tip_z"], derive: "velocity", norm: "speed" });
      out.push({ id: "flange", label: "flange position", unit: "m", columns: ["flange_x", "flange_y", "flange_z"], derive: "value" });
      break;
    case "measured_cf":
    case "force":
      out.push({ id: "forces", label: "forces", unit: "N", columns: cols, derive: "value", norm: "|f|" });
      break;
    case "pose":
      out.push({ id: "position", label: "position", unit: "m", columns: ["x", "y", "z"], derive: "value" });
      break;
    default:
      out.push({ id: "all", label: cols.join(", "), unit: "", columns: cols, derive: "value" });
  }
  return out.filter((p) => p.columns.length && p.columns.every((c) => cols.includes(c)));
}

/** Central differences of ``v`` (N) over ``t`` (N); one-sided at the ends. */
export function velocity(t, v) {
  const n = t.length;
  const out = new Array(n).fill(0);
  for (let i = 0; i < n; i++) {
    const a = Math.max(0, i - 1);
    const b = Math.min(n - 1, i + 1);
    const dt = t[b] - t[a];
    out[i] = dt > 0 ? (v[b] - v[a]) / dt : 0;
  }
  return out;
}

/**
 * The series of ``plot`` from a samples answer ({columns, t, values}): [{name, values}], values per sample.
 */
export function seriesOf(plot, answer) {
  const index = Object.fromEntries(answer.columns.map((c, i) => [c, i]));
  let series = plot.columns.map((c) => ({ name: c, values: answer.values.map((row) => row[index[c]]) }));
  if (plot.derive === "velocity") {
    series = series.map((s) => ({ name: `d${s.name}/dt`, values: velocity(answer.t, s.values) }));
  }
  if (plot.norm) {
    const n = answer.t.length;
    const values = new Array(n);
    for (let i = 0; i < n; i++) values[i] = Math.hypot(...series.map((s) => s.values[i]));
    series.push({ name: plot.norm, values, emphasis: true });
  }
  return series;
}
