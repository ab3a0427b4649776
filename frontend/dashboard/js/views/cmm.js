// CMM: import a CSV or DFQ file of CMM results; compute an offset set (Eq. 24) from
// chosen products with CMM results; activate an offset set (audited: a reason and a
// confirmation). A key without those actions (a technician's) reads the CMM'd products
// and the offset sets only.

import { el, fmt, note, table, when } from "../format.js";

export async function render(root, ctx) {
  root.append(el("h2", {}, "CMM results and offset sets"));
  if (ctx.mayChange) {
    root.append(importForm(ctx), el("hr"));
  } else {
    root.append(note("Importing CMM results and computing or activating offset sets need a quality or admin key: this one reads them only.", "muted cmm-read-only"));
  }
  const chooser = el("div", { id: "offset-chooser" });
  const heading = ctx.mayChange ? "Compute an offset set (Eq. 24) from chosen products" : "Products with CMM results";
  root.append(el("h3", {}, heading), chooser);
  await fillChooser(chooser, ctx);
  root.append(el("hr"), el("h3", {}, "Offset sets"));
  const sets = el("div", { id: "offset-sets" });
  root.append(sets);
  await fillSets(sets, ctx);
}

function importForm(ctx) {
  const file = el("input", { id: "cmm-file", type: "file", accept: ".csv,.dfq,.dfd,.dfx,text/plain" });
  const format = el("select", { id: "cmm-format" }, el("option", { value: "" }, "by file name"), el("option", { value: "csv" }, "CSV"), el("option", { value: "dfq" }, "DFQ (Q-DAS)"));
  const result = el("p", { id: "cmm-result", role: "status" });
  const submit = async (event) => {
    event.preventDefault();
    result.className = "";
    const chosen = file.files[0];
    if (!chosen) {
      result.textContent = "Choose a file first.";
      result.className = "error";
      return;
    }
    const kind = format.value || (/\.(dfq|dfd|dfx)$/i.test(chosen.name) ? "dfq" : "csv");
    try {
      const answer = await ctx.api.postText(ctx.stationPath("cmm-results"), await chosen.text(), { format: kind });
      result.textContent = `Imported ${answer.points} point results of ${answer.products} products (${answer.unchanged} already stored).`;
      await ctx.reloadContext();
      await fillChooser(document.getElementById("offset-chooser"), ctx);
    } catch (error) {
      result.textContent = `Not imported: ${error.message}`;
      result.className = "error";
    }
  };
  return el(
    "form",
    { id: "cmm-import", class: "inline", onsubmit: submit },
    el("h3", {}, "Import CMM results"),
    el("label", {}, "File ", file),
    el("label", {}, "Format ", format),
    el("button", { id: "cmm-import-button", type: "submit" }, "Import"),
    result,
    note("CSV: serial, point, x, y, z[, cycle] (work frame, mm). DFQ: Q-DAS AQDEF with characteristics named <point>.<axis>."),
  );
}

async function fillChooser(root, ctx) {
  if (ctx.window.empty) {
    root.replaceChildren(note("No product matches the filters."));
    return;
  }
  const list = await ctx.api.get(ctx.path("products"), { ...ctx.range, cmm_only: true, limit: 5000 });
  if (!list.data.length) {
    root.replaceChildren(note("No product of the window has a CMM result: import one first."));
    return;
  }
  const boxes = new Map();
  const use = {
    key: "use", label: "Use",
    cell: (p) => {
      const box = el("input", { type: "checkbox", checked: true, value: String(p.id), dataset: { serial: p.serial } });
      boxes.set(p.id, box);
      return box;
    },
    sort: (p) => p.id,
  };
  const rows = table(
    [
      ...(ctx.mayChange ? [use] : []),
      { key: "serial", label: "Serial", cell: (p) => p.serial },
      { key: "cycle", label: "Cycle", cell: (p) => p.cycle },
      { key: "measured", label: "Measured", cell: (p) => when(p.measured_at), sort: (p) => p.measured_at },
      { key: "offset", label: "Compensated by", cell: (p) => (p.offset_set_id === null ? "–" : `#${p.offset_set_id}`) },
    ],
    list.data,
    { id: "cmm-products", sortable: false },
  );
  const noteInput = el("input", { id: "offset-note", placeholder: "note", size: "30" });
  const result = el("div", { id: "offset-result", role: "status" });
  const compute = async (event) => {
    event.preventDefault();
    const ids = [...boxes.values()].filter((b) => b.checked).map((b) => Number(b.value));
    try {
      const made = await ctx.api.post(ctx.stationPath("offset-sets"), { product_ids: ids, note: noteInput.value });
      result.replaceChildren(note(`Offset set #${made.id} computed from ${made.product_ids.length} products.`, "ok-text"), offsetTable(made));
      await ctx.reloadContext();
      await fillSets(document.getElementById("offset-sets"), ctx);
    } catch (error) {
      result.replaceChildren(note(`Not computed: ${error.message}`, "error"));
    }
  };
  const listed = note(`${list.count} products of the window have CMM results${list.count > list.data.length ? ` (the latest ${list.data.length} listed)` : ""}.`);
  if (!ctx.mayChange) {
    root.replaceChildren(listed, el("div", { class: "scroll" }, rows));
    return;
  }
  root.replaceChildren(
    listed,
    el("div", { class: "scroll" }, rows),
    el("form", { id: "offset-form", class: "inline", onsubmit: compute },
      el("label", {}, "Note ", noteInput),
      el("button", { id: "compute-offsets", type: "submit" }, "Compute offset set")),
    result,
  );
}

function offsetTable(set) {
  const rows = Object.entries(set.offsets_mm).map(([point, d]) => ({ point, d }));
  return table(
    [
      { key: "point", label: "Point", cell: (r) => r.point },
      { key: "dx", label: "dx (mm)", cell: (r) => fmt(r.d[0]), sort: (r) => r.d[0] },
      { key: "dy", label: "dy (mm)", cell: (r) => fmt(r.d[1]), sort: (r) => r.d[1] },
      { key: "dz", label: "dz (mm)", cell: (r) => fmt(r.d[2]), sort: (r) => r.d[2] },
    ],
    rows,
    { id: `offsets-${set.id}` },
  );
}

// The offset sets and their activation; ``said`` is the last activation's outcome, shown
// again after the list is redrawn.
async function fillSets(root, ctx, said = null) {
  const sets = await ctx.api.get(ctx.stationPath("offset-sets"));
  if (!sets.data.length) {
    root.replaceChildren(note("No offset set yet."));
    return;
  }
  const why = el("input", { id: "activate-why", placeholder: "reason (audited)", size: "30" });
  const status = el("p", { id: "activate-result", role: "status", class: said ? said.cls : null }, said ? said.text : "");
  const confirmBox = el("div", { id: "activate-confirm", class: "confirm", hidden: true });
  // Putting a set in force changes every compensated value from the next product on: it
  // asks a reason (audited) and a confirmation, as the wizard's activations do.
  const ask = (id) => {
    status.textContent = "";
    status.className = "";
    if (!why.value.trim()) {
      status.textContent = "Say why the offset set is put in force: the reason is audited.";
      status.className = "error";
      why.focus();
      return;
    }
    const current = sets.data.find((s) => s.active);
    confirmBox.replaceChildren(
      el("p", {}, `Put offset set #${id} in force${current ? ` in place of #${current.id}` : ""}? ` +
        `Every product measured from now on is compensated by it (Eq. 25). Reason: “${why.value.trim()}”.`),
      el("button", { type: "button", id: "confirm-activate", onclick: () => { confirmBox.hidden = true; activate(id); } }, `Put #${id} in force`),
      " ",
      el("button", { type: "button", id: "cancel-activate", onclick: () => { confirmBox.hidden = true; } }, "Cancel"),
    );
    confirmBox.hidden = false;
  };
  const activate = async (id) => {
    try {
      const event = await ctx.api.post(`/offset-sets/${id}/activate`, { why: why.value.trim() });
      const done = { text: `Offset set #${event.activated_id} is in force (by ${event.who}, ${when(event.at)}).`, cls: "ok-text" };
      status.textContent = done.text;
      status.className = done.cls;
      await ctx.reloadContext();
      await fillSets(root, ctx, done);
    } catch (error) {
      status.textContent = `Not activated: ${error.message}`;
      status.className = "error";
    }
  };
  const list = table(
    [
      { key: "id", label: "Set", cell: (s) => `#${s.id}`, sort: (s) => s.id },
      { key: "made", label: "Made", cell: (s) => when(s.created_at), sort: (s) => s.created_at },
      { key: "by", label: "By", cell: (s) => s.created_by },
      { key: "products", label: "Products", cell: (s) => s.product_ids.length },
      { key: "note", label: "Note", cell: (s) => s.note },
      {
        key: "state", label: "",
        cell: (s) => (s.active ? el("strong", {}, "in force") : ctx.mayChange ? el("button", { type: "button", class: "activate", dataset: { id: String(s.id) }, onclick: () => ask(s.id) }, "Activate") : ""),
      },
    ],
    sets.data,
    { id: "offset-set-list", rowClass: (s) => (s.active ? "band-ok" : "") },
  );
  root.replaceChildren(...(ctx.mayChange ? [el("label", {}, "Reason ", why), list, confirmBox, status] : [list]));
}
