// The SPC alarms: the overview's section on GET /dashboards/{station}/alarms, the
// station's run rules (Nelson's eight or the Western Electric rules, its YAML's spc.rules)
// on every point and axis's individuals chart over the latest products. One row per point
// and axis that broke a rule (its rules, its runs, the latest), newest first; the vectors
// the 3-2-1 frame fixes are named as datums.
//
// It loads on its own after the overview's figures, so they never wait for it.

import { el, fmt, note, table, when } from "../format.js";

export function section(ctx) {
  const body = el("div", { id: "spc-alarms", dataset: { loaded: "false" } }, note("Reading the run rules…"));
  const root = el("div", {}, el("h3", {}, "SPC alarms (run rules)"), body);
  load(ctx, body).catch((error) => {
    body.replaceChildren(note(error.message, "error"));
    body.dataset.loaded = "error";
  });
  return root;
}

async function load(ctx, body) {
  const answer = await ctx.api.get(ctx.path("alarms"), ctx.range);
  const summary = note(
    `Rules ${answer.rules.join(", ")} on every point and axis over the latest ${answer.products} products ` +
      `(of at most ${answer.window_products}); centre the mean, sigma the moving range / 1.128.` +
      (answer.datums.length ? ` Datums of the 3-2-1 frame, not charted: ${answer.datums.map((d) => `${d.point}.${d.axis}`).join(", ")}.` : ""),
  );
  const vectors = byVector(answer.alarms);
  const rows = vectors.length
    ? table(
        [
          { key: "point", label: "Point", cell: (v) => v.vector },
          { key: "rules", label: "Rules broken", cell: (v) => v.rules.join(", "), sort: (v) => v.rules.length },
          { key: "runs", label: "Runs", cell: (v) => v.runs.length },
          { key: "what", label: "Latest", cell: (v) => `${v.runs[0].rule}: ${v.runs[0].description}` },
          { key: "run", label: "Products", cell: (v) => span(v.runs[0]) },
          { key: "last", label: "Last", cell: (v) => when(v.runs[0].last_measured_at), sort: (v) => v.runs[0].last_measured_at },
          { key: "sigma", label: "σ (mm)", cell: (v) => fmt(v.runs[0].sigma_mm) },
        ],
        vectors,
        { id: "spc-alarm-table", rowClass: () => "band-watch" },
      )
    : el("ul", { class: "warnings" }, el("li", { class: "none" }, "No run rule broken."));
  body.replaceChildren(rows, summary);
  body.dataset.loaded = "true";
  body.dataset.alarms = String(answer.alarms.length);
}

// One row per point and axis, the vectors whose latest run is newest first; a vector's
// runs newest first (the API's order), its rules newest first.
function byVector(alarms) {
  const vectors = new Map();
  for (const a of alarms) {
    const vector = `${a.point}.${a.axis}`;
    if (!vectors.has(vector)) vectors.set(vector, { vector, runs: [], rules: [] });
    const v = vectors.get(vector);
    v.runs.push(a);
    if (!v.rules.includes(a.rule)) v.rules.push(a.rule);
  }
  return [...vectors.values()];
}

function span(a) {
  return a.points > 1 ? `${a.first_serial} – ${a.last_serial} (${a.points})` : a.first_serial;
}
