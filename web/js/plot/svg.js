// SVG elements and axis ticks for the plots (plot/chart.js, plot/spans.js): small, and free of any view.
const NS = "http://www.w3.org/2000/svg";

/** An SVG element with attributes (``text`` sets its text content), children appended. */
export function s(tag, attrs = {}, ...children) {
  const el = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "text") el.textContent = String(v);
    else if (k === "dataset") Object.assign(el.dataset, v);
    else el.setAttribute(k, String(v));
  }
  for (const c of children.flat(Infinity)) if (c) el.append(c);
  return el;
}

/** About ``count`` round tick values covering [lo, hi] (1, 2, 5 times a power of ten). */
export function ticks(lo, hi, count = 6) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / Math.max(1, count);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((st) => st >= raw) ?? 10 * mag;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

/** A tick's label with as many decimals as its step needs. */
export function tickLabel(v, values) {
  const step = values.length > 1 ? Math.abs(values[1] - values[0]) : 1;
  const digits = Math.max(0, Math.min(6, -Math.floor(Math.log10(step) + 1e-9)));
  return v.toFixed(digits);
}

export const PALETTE = ["#1f5f99", "#c2571a", "#2e8540", "#8e3ea8", "#b3261e", "#0f8a8a", "#7a5b12", "#5b656e"];
