// The drift checks' trend on the overview (issue 15; docs/dashboard.md, Drift checks):
// each check's sphere-centre residual RMS against its limit and the update's residual
// beside it. The warnings (the last check out with its update not in force; an alarm: an
// update beyond its bounds, never applied) are the overview's, from the API.

import { el, fmt, note, PLOT_CONFIG, PLOT_LAYOUT, plotly, table, when } from "../format.js";

export async function render(root, ctx) {
  root.append(el("h3", {}, "Drift checks"));
  let checks;
  try {
    checks = await ctx.api.get(`/stations/${encodeURIComponent(ctx.station)}/drift-checks`, { limit: 200 });
  } catch (error) {
    root.append(note(`Drift checks: ${error.message}`, "error"));
    return;
  }
  if (!checks.count) {
    root.append(note("No drift check yet.", "muted"));
    return;
  }
  const data = checks.data;
  const last = data[data.length - 1];
  root.append(
    el(
      "p",
      { id: "drift-last", class: last.verdict === "out" ? "band-out" : "muted" },
      `Last check #${last.id} (${when(last.created_at)}): ${fmt(last.residual_rms_mm, 3)} mm RMS, ` +
        `${last.verdict === "out" ? "OUT of" : "within"} its ${last.limit_mm} mm limit` +
        (last.applied ? "; its update is in force." : last.alarm ? "; ALARM (see Warnings)." : "."),
    ),
  );
  const chart = el("div", { id: "drift-chart", class: "chart" });
  root.append(chart, driftTable(data));
  await plotTrend(chart, data);
}

async function plotTrend(chart, data) {
  const x = data.map((c) => c.created_at);
  await (await plotly()).react(chart, [
    {
      x, y: data.map((c) => c.residual_rms_mm), name: "residual RMS", type: "scatter",
      mode: "lines+markers", text: data.map((c) => `#${c.id}`),
      marker: { size: 7, color: data.map((c) => (c.verdict === "out" ? "#d62728" : "#1f77b4")) },
    },
    {
      x, y: data.map((c) => c.residual_rms_after_mm), name: "after the update", type: "scatter",
      mode: "markers", marker: { size: 5, color: "#2ca02c", symbol: "diamond" },
    },
    {
      x, y: data.map((c) => c.limit_mm), name: "limit", type: "scatter", mode: "lines",
      line: { color: "#ff7f0e", dash: "dash", shape: "hv" },
    },
  ], {
    ...PLOT_LAYOUT,
    height: 340,
    title: { text: "Drift checks: sphere-centre residual RMS against the limit<br><sup>red: out; green: with the proposed update</sup>" },
    xaxis: { title: { text: "checked (UTC)" } },
    yaxis: { title: { text: "mm" }, rangemode: "tozero" },
  }, PLOT_CONFIG);
}

function driftTable(data) {
  return table(
    [
      { key: "id", label: "Check", cell: (c) => `#${c.id}`, sort: (c) => c.id },
      { key: "at", label: "Checked", cell: (c) => when(c.created_at), sort: (c) => c.created_at },
      { key: "rms", label: "RMS (mm)", cell: (c) => fmt(c.residual_rms_mm, 3), sort: (c) => c.residual_rms_mm },
      { key: "limit", label: "Limit (mm)", cell: (c) => fmt(c.limit_mm, 3) },
      { key: "verdict", label: "Verdict", cell: (c) => c.verdict, cls: (c) => (c.verdict === "out" ? "nok" : "ok") },
      { key: "growth", label: "Growth (ppm)", cell: (c) => fmt(c.estimate.growth, 1) },
      { key: "applied", label: "Update", cell: (c) => (c.applied ? `in force (#${c.applied_robot_model_id})` : c.alarm ? "refused" : "proposed") },
    ],
    [...data].reverse().slice(0, 20),
    { id: "drift-table", rowClass: (c) => (c.alarm ? "band-out" : "") },
  );
}
