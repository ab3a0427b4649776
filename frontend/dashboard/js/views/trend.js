// Trend of one point: the individuals chart of its deviation per product, with the
// tolerance and the I-chart's control limits (mean ± 2.66 MR), the points at which the
// station's run rules fire ringed and named, and the moving-range chart below it
// (limit D4 MR = 3.267 MR).

import { el, fmt, note, PLOT_CONFIG, PLOT_LAYOUT, plotly } from "../format.js";

// The point and axis of a one-vector view: the chosen ones (ctx.focus, carried from the
// other views) when the filters offer them; a change is carried on.
export function pointAndAxis(root, ctx, onChange) {
  const point = el("select", { id: "v-point" }, ctx.points.map((p) => el("option", { value: p }, p)));
  const axis = el("select", { id: "v-axis" }, ctx.axes.map((a) => el("option", { value: a }, a)));
  if (ctx.axes.length === 3) axis.value = "z";
  if (ctx.points.includes(ctx.focus.point)) point.value = ctx.focus.point;
  if (ctx.axes.includes(ctx.focus.axis)) axis.value = ctx.focus.axis;
  const changed = () => {
    ctx.choose({ point: point.value, axis: axis.value });
    onChange();
  };
  point.addEventListener("change", changed);
  axis.addEventListener("change", changed);
  root.append(el("div", { class: "inline" }, el("label", {}, "Point ", point), el("label", {}, "Axis ", axis)));
  return { point, axis };
}

export async function render(root, ctx) {
  root.append(el("h2", {}, "Trend of one point"));
  if (ctx.window.empty) {
    root.append(note("No product matches the filters."));
    return;
  }
  const body = el("div");
  const chart = el("div", { id: "trend-chart", class: "chart" });
  const ranges = el("div", { id: "mr-chart", class: "chart short" });
  const daily = el("div", { id: "daily-chart", class: "chart" });
  const redraw = () => draw().catch((e) => body.replaceChildren(note(e.message, "error")));
  const choice = pointAndAxis(root, ctx, redraw);
  const limit = el(
    "select",
    { id: "v-limit", onchange: redraw },
    [500, 2000, 5000, 20000].map((n) => el("option", { value: String(n), selected: n === 2000 }, String(n))),
  );
  choice.point.parentElement.parentElement.append(el("label", {}, "Latest products drawn ", limit));
  root.append(body, chart, ranges, daily);
  const draw = async () => {
    const asked = { ...ctx.range, point: choice.point.value };
    const [data, days, timeline] = await Promise.all([
      ctx.api.get(ctx.path("individuals"), { ...asked, axis: choice.axis.value, limit: limit.value }),
      ctx.api.get(ctx.path("trend"), { ...asked, bucket: "day" }),
      ctx.api.get(ctx.path("events"), ctx.range),
    ]);
    body.replaceChildren(summary(data));
    await plot(chart, data, timeline.events);
    // a point of the chart opens its product
    if (chart.removeAllListeners) chart.removeAllListeners("plotly_click");
    chart.on("plotly_click", (event) => {
      const hit = event.points[0];
      if (!hit || hit.curveNumber > 1) return;
      // the deviation trace's point, or a run-rule ring ("serial: rules")
      const serial = hit.curveNumber === 0 ? data.serials[hit.pointIndex] : String(hit.text).split(":")[0];
      ctx.open("product", { serial, point: data.point, axis: data.axis });
    });
    await plotRanges(ranges, data);
    await plotDaily(daily, days, data, timeline.events);
    chart.dataset.drawn = `${data.point}.${data.axis}`;
  };
  await draw();
}

function summary(d) {
  const items = [
    ["n", String(d.n)],
    ["centre (mm)", fmt(d.centre_mm)],
    ["mean moving range (mm)", fmt(d.moving_range_mm)],
    ["UCL (mm)", fmt(d.ucl_mm)],
    ["LCL (mm)", fmt(d.lcl_mm)],
    ["MR UCL (mm)", fmt(d.mr_ucl_mm)],
    ["tolerance (mm)", `± ${fmt(d.tolerance_mm, 2)}`],
    ["run rules fired", Object.keys(d.rule_points).join(", ") || "none"],
  ];
  return el(
    "div",
    {},
    el("dl", { id: "trend-summary", class: "summary" }, items.flatMap(([k, v]) => [el("dt", {}, k), el("dd", { dataset: { key: k } }, v)])),
    d.datum
      ? note(`${d.point} ${d.axis} is a datum of the 3-2-1 frame: the frame fixes it by construction, so it does not vary and has no control limits or capability.`)
      : null,
    d.truncated
      ? note(`The individuals chart draws the latest ${d.serials.length} of the window's ${d.n} products; its centre line and limits are theirs. The daily chart below covers the whole window.`)
      : null,
  );
}

// What changed the measurement (GET /dashboards/{s}/events) inside [first, last]: a dotted
// vertical line each, coloured by what it put in force, labelled at the top.
const EVENT_COLOURS = { calibration: "#6a51a3", robot: "#8c564b", offset_set: "#17becf" };

function eventMarks(events, first, last) {
  const inside = events.filter((e) => e.at >= first && e.at <= last);
  return {
    shapes: inside.map((e) => ({
      type: "line", xref: "x", yref: "paper", x0: e.at, x1: e.at, y0: 0, y1: 1,
      line: { color: EVENT_COLOURS[e.subject] || "#555", dash: "dot", width: 1.5 },
    })),
    annotations: inside.map((e) => ({
      x: e.at, xref: "x", y: 1, yref: "paper", yanchor: "top", text: e.label, textangle: -90,
      showarrow: false, font: { size: 10, color: EVENT_COLOURS[e.subject] || "#555" },
      hovertext: `${e.label} by ${e.who}: ${e.why}`,
    })),
  };
}

async function plot(chart, d, events) {
  const x = d.measured_at;
  const first = x[0];
  const last = x[x.length - 1];
  const marks = eventMarks(events, first, last);
  // Limits as shapes: cheaper to draw than traces, and named in the legend-free title.
  const line = (y, color, dash) => ({
    type: "line", xref: "paper", x0: 0, x1: 1, y0: y, y1: y, line: { color, dash, width: 1.5 },
  });
  const shapes = [
    line(d.centre_mm, "#2ca02c", "solid"),
    line(d.ucl_mm, "#ff7f0e", "dash"),
    line(d.lcl_mm, "#ff7f0e", "dash"),
    line(d.tolerance_mm, "#d62728", "solid"),
    line(-d.tolerance_mm, "#d62728", "solid"),
  ].filter((shape) => shape.y0 !== null);
  const many = d.serials.length > 300;
  const fired = flagged(d);
  await (await plotly()).react(chart, [
    {
      x, y: d.deviation_mm, text: d.serials, name: "deviation",
      mode: many ? "markers" : "lines+markers", type: "scatter",
      marker: { size: many ? 4 : 6, color: d.ok.map((ok) => (ok ? "#1f77b4" : "#d62728")) },
      line: { width: 1, color: "#1f77b4" },
    },
    {
      x: fired.map(([i]) => x[i]), y: fired.map(([i]) => d.deviation_mm[i]),
      text: fired.map(([i, rules]) => `${d.serials[i]}: ${rules.join(", ")}`), name: "run rules",
      mode: "markers", type: "scatter", hoverinfo: "text",
      marker: { size: 13, symbol: "circle-open", color: "#ff7f0e", line: { width: 2 } },
    },
  ], {
    ...PLOT_LAYOUT,
    title: {
      text: `${d.point} ${d.axis}: deviation per product (individuals chart)<br>` +
        "<sup>green centre, orange UCL/LCL, red tolerance; NOK products red; ringed: a run rule fires; dotted: a calibration, robot model or offset set put in force</sup>",
    },
    xaxis: { title: { text: "measured (UTC)" }, range: [first, last] },
    yaxis: { title: { text: "deviation from nominal (mm)" }, zeroline: true },
    shapes: [...shapes, ...marks.shapes],
    annotations: marks.annotations,
    showlegend: false,
    height: 460,
  }, PLOT_CONFIG);
  chart.dataset.events = String(marks.shapes.length);
}

// Per drawn point, the run rules that fire there: [[index, [rules]], ...] in order.
function flagged(d) {
  const at = new Map();
  for (const [rule, points] of Object.entries(d.rule_points)) {
    for (const i of points) at.set(i, [...(at.get(i) || []), rule]);
  }
  return [...at.entries()].sort((a, b) => a[0] - b[0]);
}

// The moving-range chart below the individuals chart: |x_i - x_i-1| per product against
// its centre MR and its upper limit D4 MR (its lower limit is 0).
async function plotRanges(chart, d) {
  const x = d.measured_at.slice(1);
  const y = d.deviation_mm.slice(1).map((v, i) => Math.abs(v - d.deviation_mm[i]));
  const line = (value, color, dash) => ({
    type: "line", xref: "paper", x0: 0, x1: 1, y0: value, y1: value, line: { color, dash, width: 1.5 },
  });
  const shapes = [line(d.moving_range_mm, "#2ca02c", "solid"), line(d.mr_ucl_mm, "#ff7f0e", "dash")]
    .filter((shape) => shape.y0 !== null);
  await (await plotly()).react(chart, [
    { x, y, text: d.serials.slice(1), name: "moving range", mode: "lines+markers", type: "scatter",
      marker: { size: 4, color: "#1f77b4" }, line: { width: 1, color: "#1f77b4" } },
  ], {
    ...PLOT_LAYOUT,
    title: { text: `${d.point} ${d.axis}: moving range (MR chart)<br><sup>green MR, orange UCL = 3.267 MR</sup>` },
    xaxis: { title: { text: "measured (UTC)" }, range: [x[0], x[x.length - 1]] },
    yaxis: { title: { text: "moving range (mm)" }, rangemode: "tozero" },
    shapes,
    showlegend: false,
    height: 260,
  }, PLOT_CONFIG);
  chart.dataset.ranges = String(y.length);
}

// The whole window, a point per UTC day: the day's mean deviation (from the store's
// per-day sums) against the tolerance.
async function plotDaily(chart, days, d, events) {
  const k = ["x", "y", "z"].indexOf(d.axis);
  const x = days.data.map((b) => b.start);
  const first = x[0];
  const last = x[x.length - 1];
  const marks = eventMarks(events, first, last);
  const line = (y, name) => ({
    x: [first, last], y: [y, y], name, mode: "lines", type: "scatter",
    line: { color: "#d62728", width: 1.5 }, hoverinfo: "name+y",
  });
  await (await plotly()).react(chart, [
    {
      x, y: days.data.map((b) => b.mean_deviation_mm[k]), name: "daily mean",
      text: days.data.map((b) => `${b.n} products, ${b.nok} NOK`),
      mode: "lines+markers", type: "scatter", marker: { size: 4, color: "#6a51a3" }, line: { width: 1, color: "#6a51a3" },
    },
    line(d.tolerance_mm, "+tolerance"),
    line(-d.tolerance_mm, "−tolerance"),
  ], {
    ...PLOT_LAYOUT,
    title: { text: `${d.point} ${d.axis}: mean deviation per day over the window (${days.data.length} days)` },
    // a window of a few days: one tick a day, and the axis a day wider than its points
    // (a single day's point would otherwise get an axis of milliseconds)
    xaxis: x.length <= 7
      ? { title: { text: "day (UTC)" }, type: "date", dtick: 86400000, tickformat: "%Y-%m-%d",
          range: [new Date(Date.parse(first) - 43200000).toISOString(), new Date(Date.parse(last) + 43200000).toISOString()] }
      : { title: { text: "day (UTC)" } },
    yaxis: { title: { text: "mean deviation (mm)" } },
    shapes: marks.shapes,
    annotations: marks.annotations,
    height: 340,
  }, PLOT_CONFIG);
}
