// Table 1 of the paper for the chosen products: how the vectors' mean deviations
// (hybrid minus CMM) and correlation coefficients fall into its bins.

import { BIN_BANDS, correlationBin, deviationBin, el, note, pct } from "../format.js";

const DEVIATION_LABELS = ["≤ 0.1", "0.1–0.2", "0.2–0.3", "0.3–0.5", "> 0.5"];
const CORRELATION_LABELS = ["> 0.9", "0.8–0.9", "0.7–0.8", "0.6–0.7", "< 0.6"];

function rebin(values, rowOf) {
  const counts = [0, 0, 0, 0, 0];
  for (const v of values) counts[rowOf(v)] += 1;
  return counts.map((count) => ({ count, rate: values.length ? count / values.length : 0 }));
}

export async function render(root, ctx) {
  root.append(el("h2", {}, "Table 1: deviation and correlation of the vectors"));
  if (ctx.window.empty) {
    root.append(note("No product matches the filters."));
    return;
  }
  const answer = await ctx.api.get(ctx.path("correlation"), ctx.range);
  const chosen = new Set(ctx.points);
  const every = chosen.size === ctx.context.points.length && ctx.axes.length === 3;
  let deviationBins = answer.deviation_bins;
  let correlationBins = answer.correlation_bins;
  let vectors = answer.per_vector;
  if (!every) {
    // The API bins every vector; a choice of points or an axis bins the chosen ones alike.
    vectors = vectors.filter((v) => chosen.has(v.point) && ctx.axes.includes(v.axis));
    deviationBins = rebin(vectors.map((v) => Math.abs(v.mean_deviation_mm)), deviationBin);
    correlationBins = rebin(
      vectors.filter((v) => v.correlation !== null).map((v) => v.correlation),
      correlationBin,
    );
  }
  const rows = DEVIATION_LABELS.map((label, k) =>
    el(
      "tr",
      {},
      el("td", { class: `band-${BIN_BANDS[k]}` }, label),
      el("td", { dataset: { col: "dev-sum" } }, String(deviationBins[k].count)),
      el("td", { dataset: { col: "dev-rate" } }, pct(deviationBins[k].rate)),
      el("td", { class: `band-${BIN_BANDS[k]}` }, CORRELATION_LABELS[k]),
      el("td", { dataset: { col: "r-sum" } }, String(correlationBins[k].count)),
      el("td", { dataset: { col: "r-rate" } }, pct(correlationBins[k].rate)),
    ),
  );
  root.append(
    note(
      `${vectors.length} vectors of ${answer.products} products with a CMM result` +
        (every ? "" : " (the chosen points and axes)") +
        `; ${correlationBins.reduce((sum, b) => sum + b.count, 0)} of them have a correlation coefficient (a vector whose values do not vary has none).`,
    ),
    el(
      "table",
      { id: "table1", class: "grid narrow-table" },
      el(
        "thead",
        {},
        el("tr", {}, ...["Deviation (mm)", "Sum", "Rate", "Correlation coefficient", "Sum", "Rate"].map((h) => el("th", {}, h))),
      ),
      el("tbody", {}, rows),
    ),
    note("Deviation: |mean of hybrid − CMM| over the products, per vector (x, y, z of each point); r: Pearson (Eq. 26)."),
  );
}
