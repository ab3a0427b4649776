// The dashboard's shell: sign-in, the filter bar shared by every view, and the tabs.
//
// Filters resolve through GET /dashboards/{station}/window into one time window
// [start, end) that every other route takes; points and axis choose which rows and
// charts of a view are shown.

import { Api, ApiError } from "./api.js";
import { AXES, el, plotly, when } from "./format.js";
import * as overview from "./views/overview.js";
import * as points from "./views/points.js";
import * as table1 from "./views/table1.js";
import * as trend from "./views/trend.js";
import * as product from "./views/product.js";
import * as correlation from "./views/correlation.js";
import * as map from "./views/map.js";
import * as cmm from "./views/cmm.js";
import * as exporter from "./views/export.js";
import * as msa from "./views/msa.js";

const VIEWS = { overview, points, table1, trend, correlation, map, cmm, msa, export: exporter, product };
// The roles docs/api.md's role table admits to "CMM import, offset sets (compute,
// activate), exports": a technician reads the dashboard without those actions.
const CHANGERS = ["admin", "quality"];
const KEY_STORE = "hvi.dashboard.key";
const $ = (id) => document.getElementById(id);

const state = {
  api: null,
  role: null,
  station: null,
  context: null,
  window: null,
  filters: {},
  // The chosen point, axis and product, carried from view to view.
  focus: {},
  renderToken: 0,
};

function showError(error) {
  $("error").textContent = error ? String(error.message || error) : "";
}

// The address: #view, or #view?point=P01&axis=z&serial=SN0042 (what a drill-down carries).
function currentTab() {
  const name = location.hash.replace("#", "").split("?")[0];
  return name in VIEWS ? name : "overview";
}

function hashFocus() {
  const query = location.hash.split("?")[1];
  return query ? Object.fromEntries(new URLSearchParams(query)) : {};
}

// The time inputs are UTC: the page sends them with a Z.
function utc(value) {
  if (!value) return null;
  return value.length === 16 ? `${value}:00Z` : `${value}Z`;
}

function readFilters() {
  const chosen = [...$("f-points").selectedOptions].map((o) => o.value);
  return {
    start: utc($("f-start").value),
    end: utc($("f-end").value),
    first_serial: $("f-first").value.trim() || null,
    last_serial: $("f-last").value.trim() || null,
    calibration: $("f-calibration").value || null,
    offset_set: $("f-offset-set").value || null,
    points: chosen,
    axis: $("f-axis").value || null,
  };
}

// What a calibration of each kind is, in the filter's labels.
const KIND_LABELS = { robot: "robot + hand-eye", flexible: "hand-eye", stationary: "stationary" };

function fillSelect(select, options, keep) {
  const previous = keep ? select.value : "";
  select.replaceChildren(...options.map(([value, label]) => el("option", { value }, label)));
  if ([...select.options].some((o) => o.value === previous)) select.value = previous;
}

// The points filter is a searchable list: the search hides the points whose name, sensor
// or RPS role does not hold it (chosen ones stay chosen); below it, what is chosen.
function filterPoints() {
  const wanted = $("f-points-search").value.trim().toLowerCase();
  for (const option of $("f-points").options) {
    option.hidden = Boolean(wanted) && !option.dataset.search.includes(wanted) && !option.selected;
  }
}

function showChosenPoints() {
  const chosen = [...$("f-points").selectedOptions].map((o) => o.value);
  $("f-points-chosen").textContent = chosen.length ? `${chosen.length} chosen: ${chosen.join(", ")}` : "all";
}

function fillFilterOptions() {
  const c = state.context;
  fillSelect(
    $("f-calibration"),
    [
      ["", "any"],
      ...c.calibrations.map((k) => [
        String(k.id),
        `#${k.id} ${k.sensor} ${KIND_LABELS[k.kind] || k.kind} ${k.created_at.slice(0, 10)}${k.active ? " (active)" : ""}`,
      ]),
    ],
    true,
  );
  fillSelect(
    $("f-offset-set"),
    [
      ["", "any"],
      ...c.offset_sets.map((s) => [
        String(s.id),
        `#${s.id} ${s.created_at.slice(0, 10)}${s.active ? " (active)" : ""}`,
      ]),
    ],
    true,
  );
  const chosen = new Set([...$("f-points").selectedOptions].map((o) => o.value));
  $("f-points").replaceChildren(
    ...c.points.map((p) =>
      el("option", { value: p.name, selected: chosen.has(p.name), dataset: { search: `${p.name} ${p.sensor} ${p.rps_role || ""}`.toLowerCase() } }, `${p.name} (${p.sensor})`),
    ),
  );
  filterPoints();
  showChosenPoints();
}

async function loadContext() {
  const station = encodeURIComponent(state.station);
  const [context, latest] = await Promise.all([
    state.api.get(`/dashboards/${station}/context`),
    state.api.get(`/dashboards/${station}/products`, { limit: 200 }),
  ]);
  state.context = context;
  fillFilterOptions();
  $("serials").replaceChildren(...latest.data.map((p) => el("option", { value: p.serial })));
}

async function resolveWindow() {
  const f = state.filters;
  state.window = await state.api.get(`/dashboards/${encodeURIComponent(state.station)}/window`, {
    start: f.start,
    end: f.end,
    first_serial: f.first_serial,
    last_serial: f.last_serial,
    calibration: f.calibration,
    offset_set: f.offset_set,
  });
  const w = state.window;
  const span = `${when(w.start) === "–" ? "the first product" : when(w.start)} to ${
    when(w.end) === "–" ? "the last" : when(w.end)
  }`;
  let text = w.empty
    ? "No product matches the filters."
    : `${w.products} products, from ${span}.`;
  if (w.other) text += ` ${w.other} of them were measured with another calibration or offset set.`;
  const chosen = f.points.length ? `${f.points.length} points` : "all points";
  text += ` Showing ${chosen}, ${f.axis ? `axis ${f.axis}` : "all axes"}.`;
  $("window").textContent = text;
  $("window").dataset.products = String(w.products);
}

// What every view gets: the API, the station, its context and the resolved filters.
function viewContext() {
  const f = state.filters;
  const names = state.context.points.map((p) => p.name);
  return {
    api: state.api,
    station: state.station,
    path: (suffix) => `/dashboards/${encodeURIComponent(state.station)}/${suffix}`,
    stationPath: (suffix) => `/stations/${encodeURIComponent(state.station)}/${suffix}`,
    context: state.context,
    window: state.window,
    filters: f,
    range: { start: state.window.start, end: state.window.end },
    mayChange: CHANGERS.includes(state.role),
    points: f.points.length ? f.points : names,
    axes: f.axis ? [f.axis] : AXES,
    reloadContext: async () => {
      await loadContext();
      await resolveWindow();
    },
    // The point (and axis, and product) chosen in one view, carried to the others.
    focus: state.focus,
    choose: (focus) => Object.assign(state.focus, focus),
    open: (view, focus = {}) => {
      Object.assign(state.focus, focus);
      const query = new URLSearchParams(Object.entries(state.focus).filter(([, v]) => v)).toString();
      location.hash = query ? `${view}?${query}` : view;
    },
  };
}

async function render() {
  const token = ++state.renderToken;
  const name = currentTab();
  Object.assign(state.focus, hashFocus());
  for (const a of $("tabs").querySelectorAll("a")) {
    a.classList.toggle("active", a.dataset.tab === name);
  }
  const root = $("view");
  root.dataset.view = name;
  root.dataset.ready = "false";
  // The view draws into the page itself: plotly sizes a chart by its place in the layout.
  const loading = el("p", { class: "muted" }, "Loading…");
  const content = el("div");
  root.replaceChildren(loading, content);
  showError(null);
  try {
    await VIEWS[name].render(content, viewContext());
    if (token !== state.renderToken) return;
    loading.remove();
    root.dataset.ready = "true";
  } catch (error) {
    if (token !== state.renderToken) return;
    root.replaceChildren();
    showError(error);
    root.dataset.ready = "error";
  }
}

async function apply(event) {
  if (event) event.preventDefault();
  $("view").dataset.ready = "false";
  try {
    // Apply reads the store's calibrations and offset sets again (the filters keep what is
    // chosen): an activation made elsewhere, in the wizard, shows without a reload.
    if (event) await loadContext();
    state.filters = readFilters();
    await resolveWindow();
  } catch (error) {
    showError(error);
    $("view").dataset.ready = "error";
    return;
  }
  await render();
}

async function chooseStation(name) {
  state.station = name;
  $("station-name").textContent = `station ${name}`;
  await loadContext();
  await apply();
}

async function signIn(key) {
  const api = new Api(key);
  let me;
  try {
    me = await api.get("/dashboards/me");
  } catch (error) {
    if (error instanceof ApiError && error.status === 403) {
      throw new Error("This key may not use the dashboard: sign in with a quality key.");
    }
    if (error instanceof ApiError && error.status === 401) {
      throw new Error("Unknown or revoked key.");
    }
    throw error;
  }
  state.api = api;
  state.role = me.role;
  $("tabs").querySelector('[data-tab="export"]').hidden = !CHANGERS.includes(me.role);
  sessionStorage.setItem(KEY_STORE, key);
  $("who").textContent = `${me.name || "key"} (${me.role})`;
  $("sign-in").hidden = true;
  $("app").hidden = false;
  $("sign-out").hidden = false;
  const stations = await api.get("/stations");
  if (!stations.data.length) throw new Error("The store holds no station yet.");
  fillSelect($("f-station"), stations.data.map((s) => [s, s]));
  const wanted = new URLSearchParams(location.search).get("station");
  await chooseStation(stations.data.includes(wanted) ? wanted : stations.data[0]);
  // The charts library loads while the engineer reads the overview, once it is painted.
  requestIdleCallback(() => plotly().catch(showError), { timeout: 2000 });
}

function signOut() {
  sessionStorage.removeItem(KEY_STORE);
  location.reload();
}

function reset() {
  for (const id of ["f-start", "f-end", "f-first", "f-last"]) $(id).value = "";
  for (const id of ["f-calibration", "f-offset-set", "f-axis"]) $(id).value = "";
  for (const option of $("f-points").options) option.selected = false;
  $("f-points-search").value = "";
  filterPoints();
  showChosenPoints();
  apply();
}

$("sign-in-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  $("sign-in-error").textContent = "";
  try {
    await signIn($("key").value.trim());
  } catch (error) {
    $("sign-in").hidden = false;
    $("app").hidden = true;
    $("sign-in-error").textContent = error.message;
  }
});
$("filters").addEventListener("submit", apply);
$("f-points-search").addEventListener("input", filterPoints);
$("f-points").addEventListener("change", showChosenPoints);
$("reset").addEventListener("click", reset);
$("sign-out").addEventListener("click", signOut);
$("f-station").addEventListener("change", (event) => chooseStation(event.target.value));
window.addEventListener("hashchange", () => {
  if (state.window) render();
});

const stored = sessionStorage.getItem(KEY_STORE);
if (stored) {
  signIn(stored).catch((error) => {
    sessionStorage.removeItem(KEY_STORE);
    $("sign-in").hidden = false;
    $("app").hidden = true;
    $("sign-in-error").textContent = error.message;
  });
}
