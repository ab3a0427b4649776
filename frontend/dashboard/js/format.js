// Number formatting and the bands the dashboard colours by.

export const AXES = ["x", "y", "z"];

export function fmt(value, digits = 4) {
  if (value === null || value === undefined || Number.isNaN(value)) return "–";
  return Number(value).toFixed(digits);
}

export function pct(rate, digits = 2) {
  if (rate === null || rate === undefined) return "–";
  return `${(100 * rate).toFixed(digits)} %`;
}

export function when(iso) {
  if (!iso) return "–";
  return iso.replace("T", " ").replace(/(\.\d+)?(Z|\+00:00)$/, "") + " UTC";
}

// Cpk bands (context.cpk_capable, context.cpk_minimum): capable, watch, out.
export function cpkBand(cpk, context) {
  if (cpk === null || cpk === undefined) return "none";
  if (cpk >= context.cpk_capable) return "ok";
  if (cpk >= context.cpk_minimum) return "watch";
  return "out";
}

// Table 1 rows, as backend/services/dashboards.py bins them.
export function deviationBin(absDeviation) {
  const uppers = [0.1, 0.2, 0.3, 0.5];
  for (let k = 0; k < uppers.length; k++) if (absDeviation <= uppers[k]) return k;
  return 4;
}

export function correlationBin(r) {
  if (r > 0.9) return 0;
  const lowers = [0.8, 0.7, 0.6];
  for (let k = 0; k < lowers.length; k++) if (r >= lowers[k]) return k + 1;
  return 4;
}

// Colour of a Table 1 row: the first rows are good, the last bad.
export const BIN_BANDS = ["ok", "ok", "watch", "watch", "out"];

export function el(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attributes)) {
    if (value === null || value === undefined || value === false) continue;
    if (name === "class") node.className = value;
    else if (name === "dataset") Object.assign(node.dataset, value);
    else if (name.startsWith("on")) node.addEventListener(name.slice(2), value);
    else node.setAttribute(name, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

// A table from column definitions {key, label, cell(row) -> text|Node, cls(row), sort(row)}.
// Clicking a header sorts by that column (again: the other way).
export function table(columns, rows, { id, rowClass, sortable = true } = {}) {
  let order = { key: null, sign: 1 };
  const body = el("tbody");
  const fill = () => {
    body.replaceChildren();
    let sorted = rows;
    if (order.key !== null) {
      const column = columns.find((c) => c.key === order.key);
      const value = column.sort || column.cell;
      sorted = [...rows].sort((a, b) => {
        const va = value(a);
        const vb = value(b);
        if (va === vb) return 0;
        if (va === null || va === undefined || va === "–") return 1;
        if (vb === null || vb === undefined || vb === "–") return -1;
        return (va < vb ? -1 : 1) * order.sign;
      });
    }
    for (const row of sorted) {
      const tr = el("tr", { class: rowClass ? rowClass(row) : null });
      for (const column of columns) {
        const content = column.cell(row);
        tr.append(
          el("td", { class: column.cls ? column.cls(row) : null, dataset: { col: column.key } }, content),
        );
      }
      body.append(tr);
    }
  };
  const head = el(
    "tr",
    {},
    columns.map((column) =>
      el(
        "th",
        {
          dataset: { col: column.key },
          title: sortable ? "sort" : null,
          onclick: sortable
            ? () => {
                order = { key: column.key, sign: order.key === column.key ? -order.sign : 1 };
                for (const th of head.children) th.removeAttribute("aria-sort");
                head
                  .querySelector(`th[data-col="${column.key}"]`)
                  .setAttribute("aria-sort", order.sign > 0 ? "ascending" : "descending");
                fill();
              }
            : null,
        },
        column.label,
      ),
    ),
  );
  fill();
  return el("table", { id, class: "grid" }, el("thead", {}, head), body);
}

export function note(text, cls = "muted") {
  return el("p", { class: cls }, text);
}

// plotly.js (4.8 MB) is loaded when a view first draws a chart, not with the page, so
// signing in and the overview do not wait for it.
let plotlyLoading = null;

export function plotly() {
  if (!plotlyLoading) {
    plotlyLoading = new Promise((resolve, reject) => {
      const script = document.createElement("script");
      script.src = "vendor/plotly.min.js";
      script.onload = () => resolve(window.Plotly);
      script.onerror = () => {
        plotlyLoading = null;
        reject(new Error("could not load the charts library (vendor/plotly.min.js)"));
      };
      document.head.append(script);
    });
  }
  return plotlyLoading;
}

export const PLOT_CONFIG = { displaylogo: false, responsive: true };
export const PLOT_LAYOUT = {
  margin: { l: 60, r: 20, t: 40, b: 50 },
  paper_bgcolor: "#fff",
  plot_bgcolor: "#fafafa",
  font: { family: "system-ui, sans-serif", size: 12 },
};
