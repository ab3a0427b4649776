// MSA: the station's measurement system analyses (AIAG MSA; GET /stations/{s}/msa-studies).
// A study's verdict per point and axis, worst first as the station stores them: a gauge
// R&R green under 10 % of tolerance, amber from 10 to 30 %, red over 30 % (ndc beside it,
// AIAG asks >= 5); a Type-1 study green when Cg and Cgk are both >= 1.33, red otherwise.
// Locating points' fixed axes are datums (no verdict), listed last. The points and axis
// filters apply; the time window does not (a study names its own products).

import { el, fmt, note, table, when } from "../format.js";

// Colour band of a verdict.
export const VERDICT_BANDS = {
  acceptable: "ok",
  conditional: "watch",
  unacceptable: "out",
  capable: "ok",
  "not capable": "out",
};

export function band(verdict) {
  return VERDICT_BANDS[verdict] || "none";
}

function columnsOf(study) {
  const common = [
    { key: "point", label: "Point", cell: (v) => v.point },
    { key: "axis", label: "Axis", cell: (v) => v.axis },
    { key: "tol", label: "Tolerance (mm)", cell: (v) => fmt(v.tolerance_mm, 3), sort: (v) => v.tolerance_mm },
  ];
  const verdict = {
    key: "verdict",
    label: "Verdict",
    cell: (v) => (v.verdict === null ? (v.datum ? "datum" : "not analysed") : v.verdict),
    cls: (v) => `band-${band(v.verdict)}`,
  };
  const reason = { key: "reason", label: "Note", cell: (v) => v.reason, sort: (v) => v.reason };
  if (study.study === "grr") {
    return [
      ...common,
      { key: "ev", label: "EV (mm)", cell: (v) => fmt(v.ev_mm), sort: (v) => v.ev_mm },
      { key: "pv", label: "PV (mm)", cell: (v) => fmt(v.pv_mm), sort: (v) => v.pv_mm },
      {
        key: "grr_tol",
        label: "%GRR of tolerance",
        cell: (v) => fmt(v.grr_percent_tolerance, 1),
        sort: (v) => v.grr_percent_tolerance,
        cls: (v) => `band-${band(v.verdict)}`,
      },
      { key: "grr_tv", label: "%GRR of TV", cell: (v) => fmt(v.grr_percent_tv, 1), sort: (v) => v.grr_percent_tv },
      {
        key: "ndc",
        label: "ndc",
        cell: (v) => (v.ndc === undefined ? "–" : String(v.ndc)),
        sort: (v) => v.ndc,
        cls: (v) => (v.ndc === undefined ? "" : v.ndc >= 5 ? "ok" : "nok"),
      },
      verdict,
      reason,
    ];
  }
  return [
    ...common,
    { key: "n", label: "n", cell: (v) => (v.n === undefined ? "–" : String(v.n)), sort: (v) => v.n },
    { key: "bias", label: "Bias (mm)", cell: (v) => fmt(v.bias_mm), sort: (v) => v.bias_mm },
    { key: "std", label: "s (mm)", cell: (v) => fmt(v.std_mm), sort: (v) => v.std_mm },
    { key: "cg", label: "Cg", cell: (v) => fmt(v.cg, 2), sort: (v) => v.cg },
    { key: "cgk", label: "Cgk", cell: (v) => fmt(v.cgk, 2), sort: (v) => v.cgk },
    verdict,
    reason,
  ];
}

function summary(study) {
  const counts = Object.entries(study.counts)
    .filter(([, n]) => n)
    .map(([what, n]) => `${n} ${what}`)
    .join(", ");
  const parts =
    study.study === "grr"
      ? `${study.product_ids.length} parts × ${study.product_ids[0].length} repeats`
      : `a master part measured ${study.product_ids.length} times`;
  const kind = study.study === "grr" ? "Gauge R&R (ANOVA)" : "Type-1 study";
  return el(
    "div",
    { class: "cards" },
    el(
      "div",
      { id: "msa-verdict", class: `card band-${band(study.verdict)}`, dataset: { verdict: study.verdict } },
      el("span", { class: "label" }, `${kind} #${study.id}: worst vector`),
      el("span", { class: "value" }, study.verdict),
    ),
    el(
      "div",
      { class: "card" },
      el("span", { class: "label" }, "Vectors"),
      el("span", { id: "msa-counts" }, counts),
    ),
    el(
      "div",
      { class: "card" },
      el("span", { class: "label" }, "Products"),
      el("span", {}, `${parts}; by ${study.created_by}, ${when(study.created_at)}`),
    ),
  );
}

export async function render(root, ctx) {
  root.append(el("h2", {}, "Measurement system analysis"));
  const listing = await ctx.api.get(ctx.stationPath("msa-studies"), { limit: 100 });
  if (!listing.data.length) {
    root.append(
      note(
        "No MSA study of this station yet: POST /stations/{s}/msa-studies names its products " +
          "(a master part for a Type-1 study, parts × repeats for a gauge R&R); " +
          "hvi sim line --study type1|grr runs one on the simulated cell.",
      ),
    );
    return;
  }
  const picker = el(
    "select",
    { id: "msa-study" },
    listing.data.map((s) =>
      el("option", { value: String(s.id) }, `#${s.id} ${s.study} ${s.created_at.slice(0, 10)}: ${s.verdict}`),
    ),
  );
  const body = el("div", { id: "msa-body" });
  root.append(el("div", { class: "inline" }, el("label", {}, "Study ", picker)), body);
  const show = async () => {
    body.dataset.ready = "false";
    const study = await ctx.api.get(ctx.stationPath(`msa-studies/${picker.value}`));
    const chosen = new Set(ctx.points);
    const rows = study.vectors.filter((v) => chosen.has(v.point) && ctx.axes.includes(v.axis));
    const limits =
      study.study === "grr"
        ? "AIAG MSA: %GRR of tolerance under 10 % acceptable (green), 10–30 % conditional (amber), over 30 % unacceptable (red); ndc ≥ 5."
        : "Type 1: Cg = 0.2 T / 6s and Cgk = (0.1 T − |bias|) / 3s, both ≥ 1.33 capable (green), else not (red).";
    body.replaceChildren(
      summary(study),
      note(`${rows.length} vectors, worst first (click a header to sort). ${limits} Datums: the 3-2-1 locating points' fixed axes.`),
      table(columnsOf(study), rows, { id: "msa-table", rowClass: (v) => `row-${band(v.verdict)}` }),
    );
    body.dataset.ready = "true";
  };
  picker.addEventListener("change", () => show().catch((error) => body.replaceChildren(note(String(error.message || error), "error"))));
  await show();
}
