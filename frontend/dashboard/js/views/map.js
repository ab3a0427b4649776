// Panel map: the feature points at their nominal x, y on the panel outline (work frame),
// coloured by their mean deviation: signed for one axis, the length of the mean
// deviation vector for all three.

import { el, fmt, note, PLOT_CONFIG, PLOT_LAYOUT, plotly } from "../format.js";

export async function render(root, ctx) {
  root.append(el("h2", {}, "Panel map"));
  if (ctx.window.empty) {
    root.append(note("No product matches the filters."));
    return;
  }
  const stats = await ctx.api.get(ctx.path("points"), ctx.range);
  const chosen = new Set(ctx.points);
  const nominal = new Map(ctx.context.points.map((p) => [p.name, p]));
  const one = ctx.axes.length === 1 ? ctx.axes[0] : null;
  const rows = stats.data
    .filter((p) => chosen.has(p.point))
    .map((p) => {
      const means = p.axes.map((a) => a.mean_deviation_mm);
      const value = one
        ? p.axes.find((a) => a.axis === one).mean_deviation_mm
        : Math.hypot(...means.map((m) => m || 0));
      const tolerance = one ? p.axes.find((a) => a.axis === one).tolerance_mm : Math.min(...p.axes.map((a) => a.tolerance_mm));
      return { point: p.point, value, tolerance, xy: nominal.get(p.point).nominal_mm, rps: nominal.get(p.point).rps_role };
    });
  const limit = Math.max(...rows.map((r) => Math.abs(r.value || 0)), 0.01);
  const outline = ctx.context.panel.outline_mm;
  const chart = el("div", { id: "map-chart", class: "chart tall" });
  root.append(
    note(
      `${rows.length} points at their nominal position on the ${ctx.context.panel.name} (work frame x, y; mm), ` +
        (one ? `coloured by the mean deviation in ${one}.` : "coloured by the length of the mean deviation vector.") +
        ` The colour scale spans the largest |mean| shown, ${fmt(limit, 3)} mm; locating points are diamonds.`,
    ),
    chart,
  );
  const traces = [
    {
      x: outline.map((p) => p[0]), y: outline.map((p) => p[1]), mode: "lines", type: "scatter",
      name: "panel", line: { color: "#555", width: 2 }, fill: "toself", fillcolor: "rgba(200,200,200,0.15)", hoverinfo: "skip",
    },
    {
      x: rows.map((r) => r.xy[0]), y: rows.map((r) => r.xy[1]),
      text: rows.map((r) => r.point),
      customdata: rows.map((r) => `${fmt(r.value)} mm (tolerance ± ${fmt(r.tolerance, 2)})`),
      hovertemplate: "%{text}: %{customdata}<extra></extra>",
      mode: "markers+text", type: "scatter", textposition: "top center", name: "points",
      marker: {
        size: 16,
        symbol: rows.map((r) => (r.rps ? "diamond" : "circle")),
        color: rows.map((r) => r.value),
        colorscale: one ? "RdBu" : "YlOrRd",
        reversescale: true,
        cmin: one ? -limit : 0,
        cmax: limit,
        line: { color: "#333", width: 1 },
        colorbar: { title: { text: one ? `mean ${one} (mm)` : "|mean| (mm)" } },
      },
    },
  ];
  await (await plotly()).react(chart, traces, {
    ...PLOT_LAYOUT,
    title: { text: "Mean deviation on the panel" },
    xaxis: { title: { text: "x (mm)" }, scaleanchor: "y" },
    yaxis: { title: { text: "y (mm)" } },
    showlegend: false,
    height: 620,
  }, PLOT_CONFIG);
  chart.dataset.drawn = String(rows.length);
}
