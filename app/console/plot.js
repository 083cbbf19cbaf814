// Line and point plots drawn as SVG: no library, nothing fetched from elsewhere.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";

function svgEl(name, attrs, text) {
  const el = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, String(v));
  if (text !== undefined) el.textContent = text;
  return el;
}

// "nice" ticks: 1, 2 or 5 times a power of ten, about `count` of them over [lo, hi]
function ticks(lo, hi, count) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / count;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  const first = Math.ceil(lo / step) * step;
  if (!(step > 0) || first + step === first) return [lo, hi]; // a range of a few ulps: no steps
  const out = [];
  // by index, not by adding steps: a bounded loop, whatever rounding does
  for (let k = 0; k <= 4 * count + 2; k++) {
    const t = first + k * step;
    if (t > hi + step * 1e-9) break;
    out.push(+t.toPrecision(12));
  }
  return out;
}

function extent(values, pad) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) { if (v < lo) lo = v; if (v > hi) hi = v; }
  if (!isFinite(lo)) return [0, 1];
  // flat, or flat but for rounding (a range of a few ulps would give steps that do not step)
  if (hi - lo <= 1e-9 * Math.max(Math.abs(lo), Math.abs(hi))) {
    const d = Math.abs(lo) * 0.05 || 1;
    return [lo - d, hi + d];
  }
  const d = (hi - lo) * (pad || 0);
  return [lo - d, hi + d];
}

// plot(container, {xLabel, yLabel, series: [{x, y, kind: "line"|"points", cls, label}],
//                  bands: [{x0, x1, cls, label}], marks: [{x, y, cls, label}]})
function plot(container, spec) {
  const W = 720, H = 320, L = 64, R = 16, T = 16, B = 48;
  const xs = [], ys = [];
  for (const s of spec.series) { xs.push(...s.x); ys.push(...s.y); }
  for (const b of spec.bands || []) xs.push(b.x0, b.x1);
  for (const m of spec.marks || []) { xs.push(m.x); if (m.y !== undefined) ys.push(m.y); }
  const [x0, x1] = extent(xs, 0);
  const [y0, y1] = extent(ys, 0.08);
  const sx = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
  const sy = (y) => H - B - ((y - y0) / (y1 - y0)) * (H - T - B);
  const svg = svgEl("svg", { viewBox: `0 0 ${W} ${H}`, width: "100%", "aria-hidden": "true" });
  for (const b of spec.bands || []) {
    svg.append(svgEl("rect", { x: sx(b.x0), y: T, width: Math.max(0, sx(b.x1) - sx(b.x0)), height: H - T - B, class: b.cls }));
    if (b.label) svg.append(svgEl("text", { x: (sx(b.x0) + sx(b.x1)) / 2, y: T + 14, class: "band-label" }, b.label));
  }
  for (const t of ticks(x0, x1, 8)) {
    svg.append(svgEl("line", { x1: sx(t), x2: sx(t), y1: H - B, y2: H - B + 5, class: "axis" }));
    svg.append(svgEl("text", { x: sx(t), y: H - B + 18, class: "tick x" }, String(t)));
  }
  for (const t of ticks(y0, y1, 6)) {
    svg.append(svgEl("line", { x1: L, x2: W - R, y1: sy(t), y2: sy(t), class: "grid" }));
    svg.append(svgEl("text", { x: L - 6, y: sy(t) + 4, class: "tick y" }, String(t)));
  }
  svg.append(svgEl("rect", { x: L, y: T, width: W - L - R, height: H - T - B, class: "frame" }));
  svg.append(svgEl("text", { x: (L + W - R) / 2, y: H - 8, class: "label" }, spec.xLabel));
  svg.append(svgEl("text", { x: 14, y: (T + H - B) / 2, class: "label", transform: `rotate(-90 14 ${(T + H - B) / 2})` }, spec.yLabel));
  for (const s of spec.series) {
    if (s.kind === "points") {
      s.x.forEach((x, i) => svg.append(svgEl("circle", { cx: sx(x), cy: sy(s.y[i]), r: 4, class: s.cls })));
    } else {
      const d = s.x.map((x, i) => `${i ? "L" : "M"}${sx(x).toFixed(1)},${sy(s.y[i]).toFixed(1)}`).join("");
      svg.append(svgEl("path", { d, class: s.cls }));
    }
  }
  for (const m of spec.marks || []) {
    svg.append(svgEl("line", { x1: sx(m.x), x2: sx(m.x), y1: T, y2: H - B, class: m.cls }));
    if (m.y !== undefined) svg.append(svgEl("circle", { cx: sx(m.x), cy: sy(m.y), r: 5, class: m.cls }));
    // a label near the right edge goes on the line's left
    const right = sx(m.x) > W - R - 120;
    if (m.label) svg.append(svgEl("text", { x: sx(m.x) + (right ? -4 : 4), y: T + 28 + 14 * (m.row || 0), class: "mark-label", "text-anchor": right ? "end" : "start" }, m.label));
  }
  const legend = spec.series.filter((s) => s.label).map((s) => [s.cls, s.label])
    .concat((spec.marks || []).filter((m) => m.legend).map((m) => [m.cls, m.legend]));
  legend.forEach(([cls, text], i) => {
    svg.append(svgEl("rect", { x: W - R - 330, y: T + 8 + i * 16, width: 10, height: 10, class: `swatch ${cls}` }));
    svg.append(svgEl("text", { x: W - R - 314, y: T + 17 + i * 16, class: "legend" }, text));
  });
  container.replaceChildren(svg);
}

window.bfdPlot = { plot, ticks };
