// Has a sensor moved? The overview's section on GET /dashboards/{station}/change-points:
// a "moved" alarm per changed sensor naming the product from which it moved, and per
// sensor a small chart of its CUSUM sums (the largest C+ over x, y, z drawn up, the
// largest C- drawn down) against the decision interval ±h.
//
// It loads on its own after the overview's figures, so they never wait for it.

import { el, fmt, note, when, PLOT_CONFIG, PLOT_LAYOUT, plotly } from "../format.js";

export function section(ctx) {
  const body = el("div", { id: "change-points", dataset: { loaded: "false" } }, note("Testing the sensors for a change…"));
  const root = el("div", {}, el("h3", {}, "Has a sensor moved?"), body);
  load(ctx, body).catch((error) => {
    body.replaceChildren(note(error.message, "error"));
    body.dataset.loaded = "error";
  });
  return root;
}

async function load(ctx, body) {
  const answer = await ctx.api.get(ctx.path("change-points"));
  const charts = answer.sensors.map((s) => el("div", { id: `cusum-${s.sensor}`, class: "cusum-chart" }));
  body.replaceChildren(
    alarms(answer),
    el(
      "div",
      { class: "cusum-grid" },
      answer.sensors.map((s, i) =>
        el(
          "div",
          { class: `cusum ${s.status === "changed" ? "band-out" : ""}`, dataset: { sensor: s.sensor, status: s.status } },
          el("div", { class: "cusum-title" }, `${s.sensor}: ${s.status}`, el("span", { class: "muted" }, ` (${s.products} products)`)),
          charts[i],
        ),
      ),
    ),
    note(
      `Per sensor a two-sided CUSUM of its points' deviations (base frame) since its calibration in force: ` +
        `k = ${fmt(answer.limits.k, 2)}, h = ${fmt(answer.limits.h, 1)} (in-control ARL ${answer.limits.arl0_products.toLocaleString("en")} products a sensor), ` +
        `reference ${answer.limits.reference_products} products. A recalibration restarts it.`,
    ),
  );
  body.dataset.loaded = "true";
  const drawable = answer.sensors.filter((s) => s.upper.length);
  if (!drawable.length) return;
  const Plotly = await plotly();
  await Promise.all(
    drawable.map((s) => Plotly.newPlot(charts[answer.sensors.indexOf(s)], traces(s, answer.limits.h), layout(), PLOT_CONFIG)),
  );
  body.dataset.drawn = String(drawable.length);
}

function alarms(answer) {
  const moved = answer.sensors.filter((s) => s.status === "changed");
  if (!moved.length) return el("ul", { id: "moved", class: "warnings" }, el("li", { class: "none" }, "No sensor has moved."));
  return el(
    "ul",
    { id: "moved", class: "warnings" },
    moved.map((s) =>
      el(
        "li",
        { class: "warning moved", dataset: { sensor: s.sensor, serial: s.changed_from.serial } },
        `Sensor ${s.sensor} moved from product ${s.changed_from.serial} (${when(s.changed_from.measured_at)}): ` +
          `shift ${s.shift_mm.map((v) => fmt(v, 2)).join(", ")} mm (base x, y, z), seen at ${s.alarm_at.serial}. ` +
          `Check its mount and recalibrate it.`,
      ),
    ),
  );
}

function traces(s, h) {
  const x = s.upper.map((_, i) => s.series_start + i);
  const up = s.upper.map((row) => Math.max(...row));
  const down = s.lower.map((row) => -Math.max(...row));
  const limit = (value) => ({ x: [x[0], x[x.length - 1]], y: [value, value], mode: "lines", line: { color: "#a11", dash: "dash", width: 1 }, hoverinfo: "skip" });
  return [
    { x, y: up, mode: "lines", name: "C+", line: { color: "#1f77b4", width: 1 } },
    { x, y: down, mode: "lines", name: "C-", line: { color: "#ff7f0e", width: 1 } },
    limit(h),
    limit(-h),
  ];
}

function layout() {
  return {
    ...PLOT_LAYOUT,
    height: 140,
    margin: { l: 40, r: 10, t: 6, b: 24 },
    showlegend: false,
    xaxis: { title: { text: "" } },
  };
}
