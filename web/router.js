// The panel's pages and their addresses (docs/panel.md, "Pages"): one page at a time in the main area,
// chosen by the location's hash, so a page can be linked, reloaded, and left and found again with the
// browser's back and forward buttons:
//   #/live  #/runs  #/runs/12  #/compare?runs=3,4,7&align=step&step=1  #/experiments  #/experiments/5
//   #/sweeps  #/rig
// The page modules register a handler per page (on(page, fn)); each is called with the route whenever
// it is shown or its address changes. Keys: 1-6 the pages, Esc stops this page's session (app.js).
// Loaded after api.js, before the page modules. Plain script, no build: window.softpneuRouter.
(function () {
  "use strict";
  const PAGES = ["live", "runs", "compare", "experiments", "sweeps", "rig"];
  const handlers = {};
  const state = { page: null, route: null, changes: 0, pages: PAGES };
  window.softpneuRouter = state;

  // "#/runs/12?x=1" -> {page: "run", id: 12, query: URLSearchParams, path}
  function parse(hash) {
    const text = (hash || "").replace(/^#\/?/, "");
    const [path, q] = text.split("?");
    const parts = path.split("/").filter((x) => x);
    const query = new URLSearchParams(q || "");
    let page = parts[0] || "live";
    let id = parts[1] !== undefined ? Number(parts[1]) : null;
    if (id !== null && !(Number.isInteger(id) && id > 0)) id = null;
    if (page === "runs" && id !== null) page = "run";
    if (!PAGES.includes(page) && page !== "run") { page = "live"; id = null; }
    return { page, id, query, path: "#/" + path + (q ? "?" + q : "") };
  }

  function show() {
    const r = parse(location.hash);
    state.route = r;
    state.page = r.page;
    state.changes++;
    document.body.dataset.page = r.page;
    document.querySelectorAll("main > .page").forEach((el) => { el.classList.toggle("active", el.dataset.page === r.page); });
    const nav = r.page === "run" ? "runs" : r.page;
    document.querySelectorAll("#nav a").forEach((a) => {
      a.classList.toggle("active", a.dataset.page === nav);
      if (a.dataset.page === nav) a.setAttribute("aria-current", "page"); else a.removeAttribute("aria-current");
    });
    for (const fn of handlers[r.page] || []) {
      try { fn(r); } catch (e) { console.error(e); }
    }
    window.dispatchEvent(new CustomEvent("softpneu:page", { detail: r }));
  }

  // go("#/runs/3"): a new history entry; replace: the same entry (a page refining its own address)
  function go(path, replace) {
    if (path === location.hash) { show(); return; }
    if (replace) { history.replaceState(null, "", path); show(); } else location.hash = path;
  }
  function on(page, fn) { (handlers[page] = handlers[page] || []).push(fn); }

  // the theme's colours for the plots (uPlot draws on a canvas: no CSS reaches its axes)
  function theme() {
    const cs = getComputedStyle(document.documentElement);
    return { fg: cs.getPropertyValue("--fg").trim() || "#222", grid: cs.getPropertyValue("--grid").trim() || "#e0e0e0",
      mark: cs.getPropertyValue("--mark").trim() || "#7b1fa2" };
  }
  // axes in the theme's colours
  // compact: no x label and a short x axis (stacked plots that share one time axis)
  function axes(xlabel, ylabel, compact) {
    const t = theme();
    const ax = (label) => ({ label, stroke: t.fg, grid: { stroke: t.grid, width: 1 }, ticks: { stroke: t.grid, width: 1 } });
    const x = ax(compact ? undefined : xlabel), y = ax(ylabel);
    y.values = (u, vals) => vals.map((v) => (v === 0 ? "0" : Math.abs(v) >= 1e4 || Math.abs(v) < 1e-3 ? v.toExponential(1)
      : String(Number(v.toPrecision(3)))));
    if (compact) x.size = 26;
    if (ylabel) { y.labelSize = 18; y.size = 48; }
    return [x, y];
  }

  function typing(e) {
    const el = e.target;
    return el && (el.isContentEditable || ["INPUT", "TEXTAREA", "SELECT"].includes(el.tagName));
  }
  document.addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.key === "Escape") {
      // Esc stops this page's session, wherever the focus is (an editor's own Esc cancels it first)
      if (e.defaultPrevented) return;
      const S = window.softpneu;
      if (S && S.stopSession && S.session != null && !S.end) { e.preventDefault(); S.stopSession("Escape"); }
      return;
    }
    if (typing(e)) return;
    const k = Number(e.key);
    if (Number.isInteger(k) && k >= 1 && k <= PAGES.length) { e.preventDefault(); go("#/" + PAGES[k - 1]); }
  });

  window.addEventListener("hashchange", show);
  Object.assign(state, { parse, go, on, show, theme, axes });
  // the first page once every module has registered (they load after this file)
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", show);
  else setTimeout(show, 0);
})();
