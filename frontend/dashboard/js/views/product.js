// One product, opened from a point of the trend (or by serial in the address:
// #product?serial=SN0042): every point's deviation and OK/NOK against its tolerance, and
// what judged it — the calibration of each sensor, the robot model and the offset set in
// force. GET /products/{serial}?station= (every stored cycle; the latest is shown).

import { AXES, el, fmt, note, table, when } from "../format.js";

export async function render(root, ctx) {
  const serial = ctx.focus.serial;
  root.append(el("h2", {}, serial ? `Product ${serial}` : "Product"));
  if (!serial) {
    root.append(note("Open a product from a point of the trend chart."));
    return;
  }
  const cycles = await ctx.api.get(`/products/${encodeURIComponent(serial)}`, { station: ctx.station });
  const p = cycles[cycles.length - 1];
  const nok = p.points.filter((q) => !q.ok).length;
  const chosen = ctx.focus.point;
  const used = Object.entries(p.calibration_ids).map(([sensor, id]) => `${sensor} #${id}`).join(", ");
  root.append(
    el(
      "dl",
      { id: "product-summary", class: "summary" },
      [
        ["result", p.ok ? "OK" : "NOK"],
        ["NOK points", `${nok} of ${p.points.length}`],
        ["measured (UTC)", when(p.measured_at)],
        ["cycle", `${p.cycle}${cycles.length > 1 ? ` (latest of ${cycles.length})` : ""}`],
        ["calibrations", used],
        ["robot model", p.robot_model_id === null ? "nominal robot" : `#${p.robot_model_id}`],
        ["offset set", p.offset_set_id === null ? "none" : `#${p.offset_set_id}`],
      ].flatMap(([k, v]) => [el("dt", {}, k), el("dd", { dataset: { key: k } }, v)]),
    ),
    table(
      [
        { key: "point", label: "Point", cell: (q) => q.point },
        ...AXES.map((a, k) => ({ key: `d${a}`, label: `Dev ${a} (mm)`, cell: (q) => fmt(q.deviation_mm[k]), sort: (q) => q.deviation_mm[k] })),
        { key: "tol", label: "Tol ± (mm)", cell: (q) => q.tolerance_mm.map((t) => fmt(t, 2)).join(" / ") },
        { key: "result", label: "Result", cell: (q) => (q.ok ? "OK" : "NOK"), cls: (q) => (q.ok ? "ok" : "nok") },
      ],
      p.points,
      { id: "product-points", rowClass: (q) => (q.point === chosen ? "chosen" : "") },
    ),
  );
}
