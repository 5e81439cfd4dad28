// motioncal fleet page: each parameter's history for the chosen cell as a plot over time,
// its 1-sigma band shaded (SVG drawn here, nothing fetched from elsewhere). Plain JavaScript.
// fleet.js calls window.drawParameterPlots(cell) when it shows a cell (its one hook).
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const PLOT = { width: 340, height: 130, left: 62, right: 10, top: 18, bottom: 22 };

function svgNode(tag, attrs, text) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (text !== undefined) node.textContent = text;
  return node;
}

function finitePoints(history) {
  return history
    .filter((h) => Number.isFinite(h.value) && Number.isFinite(h.finished_at))
    .map((h) => ({ t: h.finished_at, v: h.value, s: Number.isFinite(h.sigma) ? h.sigma : 0, job: h.job_id }))
    .sort((a, b) => a.t - b.t);
}

// One parameter: the 1-sigma band (a polygon, value + sigma forward, value - sigma back),
// the values joined in time order, a dot per calibration with its numbers as a tooltip.
function parameterPlot(p) {
  const pts = finitePoints(p.history);
  const { width, height, left, right, top, bottom } = PLOT;
  const svg = svgNode("svg", { width, height, viewBox: `0 0 ${width} ${height}`, class: "param-plot" });
  svg.dataset.parameter = `${p.group}: ${p.name}`;
  svg.append(svgNode("text", { x: left, y: 12, "font-size": 11 }, `${p.group}: ${p.name}${p.unit ? ` (${p.unit})` : ""}`));
  if (!pts.length) {
    svg.append(svgNode("text", { x: left, y: height / 2, "font-size": 11, fill: "#888" }, "no value"));
    return svg;
  }
  let lo = Math.min(...pts.map((q) => q.v - q.s));
  let hi = Math.max(...pts.map((q) => q.v + q.s));
  if (hi - lo < 1e-12 * Math.max(1, Math.abs(hi))) { lo -= 1; hi += 1; }
  const pad = 0.08 * (hi - lo);
  lo -= pad; hi += pad;
  const t0 = pts[0].t, t1 = pts[pts.length - 1].t;
  const x = (t) => (t1 > t0 ? left + ((t - t0) / (t1 - t0)) * (width - left - right) : (left + width - right) / 2);
  const y = (v) => top + ((hi - v) / (hi - lo)) * (height - top - bottom);
  const halfWidth = pts.length === 1 ? 6 : 0; // a lone calibration: its band as a short bar
  const upper = pts.map((q) => `${x(q.t) - halfWidth},${y(q.v + q.s)}`);
  const lower = pts.map((q) => `${x(q.t) + halfWidth},${y(q.v - q.s)}`).reverse();
  if (halfWidth) { upper.push(`${x(pts[0].t) + halfWidth},${y(pts[0].v + pts[0].s)}`); lower.push(`${x(pts[0].t) - halfWidth},${y(pts[0].v - pts[0].s)}`); }
  svg.append(svgNode("polygon", { points: [...upper, ...lower].join(" "), fill: "#9ecae1", "fill-opacity": 0.55, class: "sigma-band" }));
  svg.append(svgNode("polyline", { points: pts.map((q) => `${x(q.t)},${y(q.v)}`).join(" "), fill: "none", stroke: "#08519c", "stroke-width": 1.5 }));
  for (const q of pts) {
    const dot = svgNode("circle", { cx: x(q.t), cy: y(q.v), r: 3, fill: "#08519c", class: "value-dot" });
    dot.append(svgNode("title", {}, `${q.job.slice(0, 8)} ${new Date(q.t * 1000).toLocaleString()}: ${q.v.toPrecision(6)} ± ${q.s.toPrecision(2)}`));
    svg.append(dot);
  }
  const axis = { stroke: "#888", "stroke-width": 1 };
  svg.append(svgNode("line", { x1: left, y1: top, x2: left, y2: height - bottom, ...axis }));
  svg.append(svgNode("line", { x1: left, y1: height - bottom, x2: width - right, y2: height - bottom, ...axis }));
  for (const v of [hi - pad, lo + pad]) {
    svg.append(svgNode("text", { x: left - 4, y: y(v) + 4, "font-size": 10, "text-anchor": "end" }, Number(v).toPrecision(5)));
  }
  const day = (t) => new Date(t * 1000).toLocaleDateString();
  svg.append(svgNode("text", { x: left, y: height - 6, "font-size": 10 }, day(t0)));
  if (t1 > t0) svg.append(svgNode("text", { x: width - right, y: height - 6, "font-size": 10, "text-anchor": "end" }, day(t1)));
  return svg;
}

window.drawParameterPlots = (cell) => {
  const box = document.getElementById("param-plots");
  box.replaceChildren();
  const params = (cell && cell.parameters) || [];
  document.getElementById("plots-hint").textContent = params.length
    ? `${cell.name}: each parameter over time; shaded, its 1-sigma band`
    : "no calibration with a report yet";
  for (const p of params) box.append(parameterPlot(p));
};
