// Point table: per point and axis, deviation statistics, Cp/Cpk against the tolerance,
// and the correlation with the CMM (mean deviation, Pearson r, Lilliefors p). Sortable;
// rows coloured by Cpk band, CMM cells by the Table 1 rows.

import { BIN_BANDS, correlationBin, cpkBand, deviationBin, el, fmt, note, table } from "../format.js";

export async function load(ctx) {
  const [stats, correlation] = await Promise.all([
    ctx.api.get(ctx.path("points"), ctx.range),
    ctx.api.get(ctx.path("correlation"), ctx.range),
  ]);
  const cmm = new Map(correlation.per_vector.map((v) => [`${v.point}.${v.axis}`, v]));
  const chosen = new Set(ctx.points);
  const rows = [];
  for (const point of stats.data) {
    if (!chosen.has(point.point)) continue;
    for (const axis of point.axes) {
      if (!ctx.axes.includes(axis.axis)) continue;
      rows.push({ point: point.point, n: point.n, nok: point.nok, ...axis, cmm: cmm.get(`${point.point}.${axis.axis}`) || null });
    }
  }
  return { rows, stats, correlation };
}

export async function render(root, ctx) {
  root.append(el("h2", {}, "Point table"));
  if (ctx.window.empty) {
    root.append(note("No product matches the filters."));
    return;
  }
  const { rows, correlation } = await load(ctx);
  const c = ctx.context;
  const dev = (r) => (r.cmm ? r.cmm.mean_deviation_mm : null);
  const columns = [
    { key: "point", label: "Point", cell: (r) => r.point },
    { key: "axis", label: "Axis", cell: (r) => r.axis },
    { key: "n", label: "n", cell: (r) => r.n },
    { key: "nok", label: "NOK", cell: (r) => r.nok },
    { key: "mean", label: "Mean (mm)", cell: (r) => fmt(r.mean_deviation_mm), sort: (r) => r.mean_deviation_mm },
    { key: "std", label: "Std (mm)", cell: (r) => fmt(r.std_mm), sort: (r) => r.std_mm },
    { key: "min", label: "Min (mm)", cell: (r) => fmt(r.min_mm), sort: (r) => r.min_mm },
    { key: "max", label: "Max (mm)", cell: (r) => fmt(r.max_mm), sort: (r) => r.max_mm },
    { key: "tol", label: "Tol ± (mm)", cell: (r) => fmt(r.tolerance_mm, 2), sort: (r) => r.tolerance_mm },
    { key: "cp", label: "Cp", cell: (r) => (r.datum ? "datum" : fmt(r.cp, 2)), sort: (r) => r.cp },
    { key: "cpk", label: "Cpk", cell: (r) => (r.datum ? "datum" : fmt(r.cpk, 2)), sort: (r) => r.cpk, cls: (r) => (r.datum ? "datum" : `band-${cpkBand(r.cpk, c)}`) },
    {
      key: "cmm_dev",
      label: "Mean dev. vs CMM (mm)",
      cell: (r) => fmt(dev(r)),
      sort: dev,
      cls: (r) => (r.cmm ? `band-${BIN_BANDS[deviationBin(Math.abs(dev(r)))]}` : ""),
    },
    {
      key: "r",
      label: "Pearson r",
      cell: (r) => fmt(r.cmm && r.cmm.correlation),
      sort: (r) => (r.cmm ? r.cmm.correlation : null),
      cls: (r) => (r.cmm && r.cmm.correlation !== null ? `band-${BIN_BANDS[correlationBin(r.cmm.correlation)]}` : ""),
    },
    { key: "p", label: "Lilliefors p", cell: (r) => fmt(r.cmm && r.cmm.lilliefors_p), sort: (r) => (r.cmm ? r.cmm.lilliefors_p : null) },
  ];
  root.append(
    note(
      `${rows.length} vectors; deviations are compensated minus nominal; CMM columns over the ${correlation.products} products with a CMM result. ` +
        `Cpk ≥ ${c.cpk_capable} capable (green), ≥ ${c.cpk_minimum} watch (amber), below out of band (red). ` +
        `"datum": an axis of a locating point that the 3-2-1 frame fixes, which does not vary and has no capability. Click a header to sort, a row to open its trend.`,
    ),
    table(columns, rows, { id: "point-table", rowClass: (r) => (r.datum ? "row-datum" : `row-${cpkBand(r.cpk, c)}`) }),
  );
  // a row opens its trend (the point and axis carried there)
  const body = root.querySelector("#point-table tbody");
  body.addEventListener("click", (event) => {
    const tr = event.target.closest("tr");
    if (!tr) return;
    const [point, axis] = [...tr.children].slice(0, 2).map((td) => td.textContent);
    ctx.open("trend", { point, axis });
  });
  body.classList.add("clickable");
}
