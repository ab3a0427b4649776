// Correlation of one vector with the CMM: hybrid against CMM with r and the fitted line,
// and the deviations' histogram with the fitted normal (the paper's Figure 6).

import { el, fmt, note, PLOT_CONFIG, PLOT_LAYOUT, plotly } from "../format.js";
import { pointAndAxis } from "./trend.js";

export async function render(root, ctx) {
  root.append(el("h2", {}, "Correlation of one vector with the CMM"));
  if (ctx.window.empty) {
    root.append(note("No product matches the filters."));
    return;
  }
  const body = el("div");
  const charts = el(
    "div",
    { class: "columns" },
    el("div", { id: "scatter-chart", class: "chart" }),
    el("div", { id: "histogram-chart", class: "chart" }),
  );
  const choice = pointAndAxis(root, ctx, () => draw().catch((e) => body.replaceChildren(note(e.message, "error"))));
  root.append(body, charts);
  const draw = async () => {
    const v = await ctx.api.get(ctx.path("vector"), { ...ctx.range, point: choice.point.value, axis: choice.axis.value });
    body.replaceChildren(summary(v));
    if (v.n === 0) {
      const Plotly = await plotly();
      Plotly.purge(charts.children[0]);
      Plotly.purge(charts.children[1]);
      charts.children[0].replaceChildren(note("No product of the window has a CMM result for this point."));
      charts.children[1].replaceChildren();
      return;
    }
    await scatter(charts.children[0], v);
    await histogram(charts.children[1], v);
    charts.dataset.drawn = `${v.point}.${v.axis}`;
  };
  await draw();
}

function summary(v) {
  const items = [
    ["n", String(v.n)],
    ["Pearson r", fmt(v.correlation)],
    ["slope", fmt(v.slope)],
    ["intercept (mm)", fmt(v.intercept_mm)],
    ["mean deviation (mm)", fmt(v.mean_deviation_mm)],
    ["std deviation (mm)", fmt(v.std_deviation_mm)],
    ["Lilliefors D", fmt(v.lilliefors_d)],
    ["Lilliefors p", fmt(v.lilliefors_p)],
  ];
  return el("dl", { id: "vector-summary", class: "summary" }, items.flatMap(([k, val]) => [el("dt", {}, k), el("dd", { dataset: { key: k } }, val)]));
}

async function scatter(chart, v) {
  const xs = v.cmm_mm;
  const lo = Math.min(...xs);
  const hi = Math.max(...xs);
  const traces = [
    {
      x: xs, y: v.hybrid_mm, text: v.serials,
      mode: "markers", type: "scatter", name: "products", marker: { size: xs.length > 500 ? 4 : 7, color: "#1f77b4" },
    },
  ];
  if (v.slope !== null) {
    traces.push({
      x: [lo, hi], y: [v.intercept_mm + v.slope * lo, v.intercept_mm + v.slope * hi],
      mode: "lines", type: "scatter", name: `fit: y = ${fmt(v.slope, 3)} x ${v.intercept_mm < 0 ? "−" : "+"} ${fmt(Math.abs(v.intercept_mm), 3)}`,
      line: { color: "#d62728" },
    });
  }
  await (await plotly()).react(chart, traces, {
    ...PLOT_LAYOUT,
    title: { text: `${v.point} ${v.axis}: hybrid against CMM, r = ${fmt(v.correlation)}` },
    xaxis: { title: { text: "CMM − nominal (mm)" } },
    yaxis: { title: { text: "hybrid − nominal (mm)" } },
    legend: { orientation: "h", y: -0.25 },
    height: 420,
  }, PLOT_CONFIG);
}

async function histogram(chart, v) {
  const d = v.hybrid_mm.map((h, i) => h - v.cmm_mm[i]);
  const n = d.length;
  const bins = Math.max(5, Math.min(40, Math.ceil(Math.sqrt(n)) + 2));
  const lo = Math.min(...d);
  const hi = Math.max(...d);
  const width = (hi - lo) / bins || 0.01;
  const traces = [
    {
      x: d, type: "histogram", name: "hybrid − CMM", marker: { color: "#9ecae1", line: { color: "#3182bd", width: 1 } },
      xbins: { start: lo - width / 2, end: hi + width / 2, size: width },
    },
  ];
  const m = v.mean_deviation_mm;
  const s = v.std_deviation_mm;
  if (s !== null && s > 0) {
    const xs = [];
    const ys = [];
    for (let k = 0; k <= 120; k++) {
      const x = m - 4 * s + (8 * s * k) / 120;
      xs.push(x);
      ys.push((n * width * Math.exp(-0.5 * ((x - m) / s) ** 2)) / (s * Math.sqrt(2 * Math.PI)));
    }
    traces.push({ x: xs, y: ys, type: "scatter", mode: "lines", name: `normal(${fmt(m, 3)}, ${fmt(s, 3)})`, line: { color: "#d62728" } });
  }
  await (await plotly()).react(chart, traces, {
    ...PLOT_LAYOUT,
    title: { text: `${v.point} ${v.axis}: deviations and fitted normal` },
    xaxis: { title: { text: "hybrid − CMM (mm)" } },
    yaxis: { title: { text: "products" } },
    legend: { orientation: "h", y: -0.25 },
    bargap: 0.02,
    height: 420,
  }, PLOT_CONFIG);
}
