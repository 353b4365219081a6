// A time-series chart in SVG: lines of a few thousand points, a time axis in seconds since an origin, the
// annotations of a data set on that axis, a readout under the pointer, and zoom by dragging across the plot
// (the caller re-reads the zoomed range, decimated again, so a zoom shows detail, not stretched points).
//
// SVG rather than canvas: a plot holds at most ~2 x max_points points per series (the decimated reads of
// decision 0023), few enough for the DOM, and each annotation is an element a test and a screen reader find.
import { s, ticks, tickLabel, PALETTE } from "./svg.js";

const M = { left: 64, right: 14, top: 30, bottom: 30 };

/**
 * ``el``: the container (its width is the chart's). ``onZoom(t0, t1)`` (absolute s) after a drag; ``onReset()``
 * after a double click. Returns {draw(data), element}; data: {t (absolute s), series [{name, values}],
 * origin (s), domain [t0, t1] absolute, annotations [{t, code, label}], unit}.
 */
export function createChart(el, { height = 320, onZoom = () => {}, onReset = () => {} } = {}) {
  const svg = s("svg", { class: "chart", role: "img", height });
  const readout = document.createElement("div");
  readout.className = "chart-readout";
  el.replaceChildren(svg, readout);
  let current = null;
  let geometry = null;

  function draw(data) {
    current = data;
    const width = Math.max(320, el.clientWidth || 800);
    svg.setAttribute("width", width);
    svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
    svg.replaceChildren();
    const [d0, d1] = data.domain;
    const x0 = M.left;
    const x1 = width - M.right;
    const y0 = height - M.bottom;
    const y1 = M.top;
    let lo = Infinity;
    let hi = -Infinity;
    for (const ser of data.series) for (const v of ser.values) { if (v < lo) lo = v; if (v > hi) hi = v; }
    if (!Number.isFinite(lo)) { lo = 0; hi = 1; }
    if (hi - lo < 1e-12) { lo -= 0.5 * Math.max(1e-6, Math.abs(lo)); hi += 0.5 * Math.max(1e-6, Math.abs(hi)); }
    const pad = (hi - lo) * 0.05;
    lo -= pad;
    hi += pad;
    const span = d1 > d0 ? d1 - d0 : 1;
    const X = (t) => x0 + ((t - d0) / span) * (x1 - x0);
    const Y = (v) => y0 - ((v - lo) / (hi - lo)) * (y0 - y1);
    geometry = { X, x0, x1, y0, y1, d0, span };
    svg.dataset.t0 = String(d0);
    svg.dataset.t1 = String(d1);
    svg.setAttribute("aria-label", `${data.series.map((x) => x.name).join(", ")} from ${(d0 - data.origin).toFixed(3)} s to ${(d1 - data.origin).toFixed(3)} s`);

    const clipId = `clip-${Math.random().toString(36).slice(2)}`;
    svg.append(s("defs", {}, s("clipPath", { id: clipId }, s("rect", { x: x0, y: y1, width: x1 - x0, height: y0 - y1 }))));
    const grid = s("g", { class: "grid" });
    const yt = ticks(lo, hi, 6);
    for (const v of yt) {
      grid.append(s("line", { x1: x0, x2: x1, y1: Y(v), y2: Y(v) }));
      grid.append(s("text", { class: "tick y", x: x0 - 6, y: Y(v) + 4, "text-anchor": "end", text: tickLabel(v, yt) }));
    }
    const xt = ticks(d0 - data.origin, d1 - data.origin, Math.max(3, Math.floor((x1 - x0) / 90)));
    for (const v of xt) {
      const x = X(v + data.origin);
      grid.append(s("line", { x1: x, x2: x, y1: y1, y2: y0 }));
      if (x < x1 - 24) { // the last label would sit on the axis' own label
        grid.append(s("text", { class: "tick x", x, y: y0 + 16, "text-anchor": "middle", text: tickLabel(v, xt) }));
      }
    }
    grid.append(s("text", { class: "axis-label", x: x1, y: height - 2, "text-anchor": "end", text: "t, s" }));
    grid.append(s("text", { class: "axis-label", x: 4, y: y1 - 18, text: data.unit || "" }));
    svg.append(grid);
    svg.append(s("rect", { class: "frame", x: x0, y: y1, width: x1 - x0, height: y0 - y1 }));

    const lines = s("g", { class: "lines", "clip-path": `url(#${clipId})` });
    data.series.forEach((ser, k) => {
      const pts = [];
      for (let i = 0; i < data.t.length; i++) pts.push(`${X(data.t[i]).toFixed(1)},${Y(ser.values[i]).toFixed(1)}`);
      lines.append(s("polyline", { class: ser.emphasis ? "series emphasis" : "series", points: pts.join(" "),
        stroke: ser.emphasis ? "#1d2328" : PALETTE[k % PALETTE.length], dataset: { series: ser.name } }));
    });
    svg.append(lines);

    // Annotations: a line across the plot, a marker on the time axis, the label above the plot.
    const notes = s("g", { class: "annotations" });
    let lastLabelX = -Infinity;
    for (const a of data.annotations || []) {
      if (a.t < d0 || a.t > d1) continue;
      const x = X(a.t);
      const shown = x - lastLabelX > 70; // labels closer than that would overlap; the title still has it
      if (shown) lastLabelX = x;
      notes.append(s("g", { class: "annotation", dataset: { t: String(a.t), code: String(a.code), label: a.label } },
        s("title", { text: `${(a.t - data.origin).toFixed(3)} s: ${a.code} · ${a.label}` }),
        s("line", { x1: x, x2: x, y1: y1, y2: y0 }),
        s("path", { class: "marker", d: `M${x},${y0} l-5,8 h10 z` }),
        // a label near the right end is drawn to the left of its line, not cut off by the plot's edge
        shown ? s("text", { x: x1 - x < 160 ? x - 3 : x + 3, y: y1 - 5, "text-anchor": x1 - x < 160 ? "end" : "start",
          text: `${a.code} · ${a.label}` }) : null));
    }
    svg.append(notes);
    const legend = s("g", { class: "legend" });
    let lx = x0 + 4;
    data.series.forEach((ser, k) => {
      legend.append(s("rect", { x: lx, y: 4, width: 10, height: 3, fill: ser.emphasis ? "#1d2328" : PALETTE[k % PALETTE.length] }));
      legend.append(s("text", { x: lx + 14, y: 10, text: ser.name }));
      lx += 24 + 7 * ser.name.length;
    });
    svg.append(legend);
    svg.append(s("line", { class: "cursor", x1: -10, x2: -10, y1: y1, y2: y0 }));
    svg.append(s("rect", { class: "brush", x: 0, y: y1, width: 0, height: y0 - y1, visibility: "hidden" }));
    readout.textContent = "";
  }

  // --- pointer: readout, drag to zoom, double click to reset ---------------------------------------------------
  const tAt = (clientX) => {
    const r = svg.getBoundingClientRect();
    const x = Math.min(geometry.x1, Math.max(geometry.x0, clientX - r.left));
    return geometry.d0 + ((x - geometry.x0) / (geometry.x1 - geometry.x0)) * geometry.span;
  };
  let dragFrom = null;
  svg.addEventListener("pointerdown", (e) => {
    if (!geometry || e.button !== 0) return;
    dragFrom = tAt(e.clientX);
    svg.setPointerCapture(e.pointerId);
  });
  svg.addEventListener("pointermove", (e) => {
    if (!geometry || !current) return;
    const t = tAt(e.clientX);
    const cursor = svg.querySelector(".cursor");
    const x = geometry.X(t);
    cursor.setAttribute("x1", x);
    cursor.setAttribute("x2", x);
    const i = nearest(current.t, t);
    if (i >= 0) {
      readout.textContent = `t ${(current.t[i] - current.origin).toFixed(3)} s · ` +
        current.series.map((ser) => `${ser.name} ${Number(ser.values[i]).toPrecision(4)}`).join(" · ");
    }
    if (dragFrom !== null) {
      const brush = svg.querySelector(".brush");
      const a = geometry.X(Math.min(dragFrom, t));
      brush.setAttribute("x", a);
      brush.setAttribute("width", Math.abs(geometry.X(t) - geometry.X(dragFrom)));
      brush.setAttribute("visibility", "visible");
    }
  });
  svg.addEventListener("pointerup", (e) => {
    if (dragFrom === null) return;
    const t = tAt(e.clientX);
    const [a, b] = [Math.min(dragFrom, t), Math.max(dragFrom, t)];
    dragFrom = null;
    svg.querySelector(".brush")?.setAttribute("visibility", "hidden");
    if (geometry.X(b) - geometry.X(a) > 4) onZoom(a, b);
  });
  svg.addEventListener("dblclick", () => onReset());
  return { draw, element: svg };
}

/** Index of the sample of sorted ``t`` nearest ``x``; -1 when empty. */
function nearest(t, x) {
  if (!t.length) return -1;
  let lo = 0;
  let hi = t.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (t[mid] < x) lo = mid; else hi = mid;
  }
  return Math.abs(t[lo] - x) <= Math.abs(t[hi] - x) ? lo : hi;
}
