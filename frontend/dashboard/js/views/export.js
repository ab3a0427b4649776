// Export the filtered products as CSV (every stored value) or Q-DAS DFQ.

import { el, note } from "../format.js";

function download(name, text, type) {
  const url = URL.createObjectURL(new Blob([text], { type }));
  const link = el("a", { href: url, download: name });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

export async function render(root, ctx) {
  root.append(el("h2", {}, "Export"));
  if (!ctx.mayChange) {
    root.append(note("Exports need a quality or admin key: this one reads the dashboard only.", "muted export-refused"));
    return;
  }
  if (ctx.window.empty) {
    root.append(note("No product matches the filters."));
    return;
  }
  const status = el("p", { id: "export-result", role: "status" });
  // The file's name carries its window: station_from_to (UTC, to the minute; the window's
  // own bounds, else the first and last product stored).
  const compact = (iso) => (iso ? iso.slice(0, 16).replace(/[-:]/g, "") : "");
  const from = compact(ctx.window.start || ctx.context.first_measured_at);
  const to = compact(ctx.window.end || ctx.context.last_measured_at);
  const stamp = from || to ? `${from || "start"}_${to || "end"}` : "";
  const run = (kind) => async () => {
    status.className = "";
    status.textContent = `Exporting ${kind.toUpperCase()}…`;
    try {
      const text = await ctx.api.getText(`/exports/${encodeURIComponent(ctx.station)}/products.${kind}`, ctx.range);
      const name = `${ctx.station}_${stamp || "all"}.${kind}`;
      download(name, text, kind === "csv" ? "text/csv" : "text/plain");
      const lines = text.split("\n").filter(Boolean).length;
      status.textContent = `${name}: ${lines} lines, ${text.length} bytes.`;
      status.dataset.lines = String(lines);
    } catch (error) {
      status.textContent = `Not exported: ${error.message}`;
      status.className = "error";
    }
  };
  root.append(
    note(
      `The ${ctx.window.products} products of the filters' time window, every point and axis ` +
        "(the point and axis filters choose what the views show, not what is exported).",
    ),
    el("div", { class: "inline" },
      el("button", { id: "export-csv", type: "button", onclick: run("csv") }, "Download CSV"),
      el("button", { id: "export-dfq", type: "button", onclick: run("dfq") }, "Download DFQ")),
    status,
  );
}
