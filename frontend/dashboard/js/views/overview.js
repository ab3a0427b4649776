// Overview: the window's products and OK/NOK rate, the latest products, what is in
// force, and warnings (old calibrations, points drifting out of their band), and whether
// a sensor has moved (./change_points.js).

import { el, fmt, note, pct, table, when } from "../format.js";
import * as changePoints from "./change_points.js";
import * as spcAlarms from "./spc_alarms.js";
import * as drift from "./drift.js";

export async function render(root, ctx) {
  const age = el("input", { id: "max-age", type: "number", min: "1", step: "1", value: "90", size: "5" });
  const recent = el("input", { id: "recent", type: "number", min: "2", step: "1", value: "20", size: "5" });
  const body = el("div", { id: "overview-body" });
  const load = async () => {
    const o = await ctx.api.get(ctx.path("overview"), {
      ...ctx.range,
      max_calibration_age_days: age.value,
      recent: recent.value,
    });
    const checks = el("div", { id: "drift-checks" });
    body.replaceChildren(...content(o, ctx), checks);
    await drift.render(checks, ctx);
    body.dataset.loaded = `${age.value}/${recent.value}`;
  };
  root.append(
    el("h2", {}, "Overview"),
    el(
      "form",
      {
        class: "inline",
        onsubmit: (event) => {
          event.preventDefault();
          load().catch((error) => body.replaceChildren(note(error.message, "error")));
        },
      },
      el("label", {}, "Warn when a calibration is older than ", age, " days"),
      el("label", {}, "Drift over the latest ", recent, " products"),
      el("button", { type: "submit" }, "Update"),
    ),
    body,
  );
  await load();
}

function content(o, ctx) {
  const cards = el(
    "div",
    { class: "cards" },
    card("Products", String(o.products), "products"),
    card("OK", String(o.ok), "ok"),
    card("NOK", String(o.nok), "nok"),
    card("OK rate", pct(o.ok_rate), "ok-rate"),
  );
  const warnings = el(
    "ul",
    { id: "warnings", class: "warnings" },
    o.warnings.length
      ? o.warnings.map((w) => el("li", { class: `warning ${w.kind}`, dataset: { kind: w.kind } }, w.message))
      : el("li", { class: "none" }, "No warnings."),
  );
  const calibrations = table(
    [
      { key: "sensor", label: "Sensor", cell: (c) => c.sensor },
      { key: "id", label: "Calibration", cell: (c) => (c.id === null ? "none" : `#${c.id}`) },
      { key: "made", label: "Made", cell: (c) => when(c.created_at) },
      { key: "age", label: "Age (days)", cell: (c) => fmt(c.age_days, 1), sort: (c) => c.age_days },
    ],
    o.calibrations,
    { id: "active-calibrations", rowClass: (c) => (c.id === null || c.too_old ? "band-out" : "") },
  );
  const offset = o.offset_set
    ? el(
        "p",
        { id: "active-offset-set" },
        `Offset set #${o.offset_set.id}, made ${when(o.offset_set.created_at)} from ${o.offset_set.products} products`,
        o.offset_set.note ? ` (${o.offset_set.note})` : "",
      )
    : el("p", { id: "active-offset-set", class: "muted" }, "No offset set in force: values are not compensated.");
  const latest = table(
    [
      { key: "serial", label: "Serial", cell: (p) => p.serial },
      { key: "cycle", label: "Cycle", cell: (p) => p.cycle },
      { key: "measured", label: "Measured", cell: (p) => when(p.measured_at), sort: (p) => p.measured_at },
      { key: "result", label: "Result", cell: (p) => (p.ok ? "OK" : "NOK"), cls: (p) => (p.ok ? "ok" : "nok") },
      { key: "nok_points", label: "NOK points", cell: (p) => p.nok_points },
      { key: "offset", label: "Offset set", cell: (p) => (p.offset_set_id === null ? "–" : `#${p.offset_set_id}`) },
      { key: "cmm", label: "CMM", cell: (p) => (p.cmm ? "yes" : "") },
    ],
    o.latest,
    { id: "latest-products" },
  );
  return [
    cards,
    el("h3", {}, "Warnings"),
    warnings,
    changePoints.section(ctx),
    spcAlarms.section(ctx),
    el("div", { class: "columns" },
      el("div", {}, el("h3", {}, "Calibrations in force"), calibrations),
      el("div", {}, el("h3", {}, "Offset set in force"), offset,
        el("h3", {}, `Latest products (${o.latest.length} of ${o.products})`), latest),
    ),
  ];
}

function card(label, value, id) {
  return el("div", { class: `card ${id}` }, el("span", { class: "label" }, label), el("span", { class: "value", id: `card-${id}` }, value));
}
