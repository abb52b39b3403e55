// A run's page, #/runs/ID (docs/panel.md, "A run's page"): the whole run on plots that share one time
// cursor and one zoom, the run's stored events as labelled marks on every plot, the 3D view replaying the
// run at the cursor, its per-step metrics, metrics, editable tags and notes, its provenance, and its
// samples to download (CSV; Parquet and npz when the server offers them). Loaded after app.js (it uses
// its replay and formatting). Plain script, no build: window.softpneuRunPage; its state for tests is
// window.softpneu.runPage.
(function () {
  "use strict";
  const $ = (id) => document.getElementById(id);
  const API = window.softpneuApi;
  const S = window.softpneu;
  const router = window.softpneuRouter;
  const MAX_POINTS = 4000;  // samples per channel drawn (the stored ones, every N-th)
  const SYNC = "softpneu-run";
  // how each stored event kind is labelled on the plots
  const LABEL = {
    setpoint: (e) => `setpoint θ*=${num(e.data && e.data.theta)}`,
    step: (e) => `step ${e.data && e.data.step !== undefined ? e.data.step : ""}`,
    pause: () => "pause", resume: () => "resume",
    disturbance: (e) => "disturbance" + (e.data ? " " + Object.entries(e.data).filter(([k]) => k !== "step")
      .map(([k, v]) => `${k}=${num(v)}`).join(" ") : ""),
    suspender: (e) => `suspender ${e.data ? `${e.data.channel} ${e.data.action}` : ""}`,
    start: () => "start", venting: (e) => `vented ${e.data && typeof e.data.waited_s === "number" ? e.data.waited_s.toFixed(1) + " s" : ""}`,
    overrun: () => "overrun", fault: () => "fault", stop: () => "stop", end: (e) => `end ${e.data ? e.data.status : ""}`,
  };
  const COLOR = { fault: "#d50000", stop: "#ef6c00", end: "#546e7a", pause: "#8a5300", resume: "#2e7d32",
    suspender: "#c62828", overrun: "#ad1457", disturbance: "#00838f", step: "#6a1b9a", setpoint: "#1565c0" };

  const page = S.runPage = { id: null, loaded: 0, drawn: 0, marks: [], points: 0, cursor: null, replay: null,
    zoom: null, plots: [], formats: ["csv"], saved: 0, error: null };
  let plots = [], data = null, run = null, syncing = false;

  function num(v) { return S.metric ? S.metric(v) : String(v); }

  // -- export formats: CSV always; Parquet and npz only where the server offers them ------------------------
  let formatsAsked = null;
  function formats() {
    if (!formatsAsked) {
      formatsAsked = API.meta().then((m) => {
        // GET /api/meta may name the sample formats; else each is asked for once, of one sample of one
        // channel (a 422 for the format: not offered)
        if (m && Array.isArray(m.sample_formats)) return ["csv"].concat(m.sample_formats.filter((f) => f !== "csv"));
        return probe();
      }).catch(() => ["csv"]);
    }
    return formatsAsked;
  }
  async function probe() {
    const out = ["csv"];
    const id = page.id;
    if (id == null) return out;
    for (const f of ["parquet", "npz"]) {
      try {
        const r = await API.request("GET", `/api/runs/${id}/samples?format=${f}&channels=t&every=1000000000`);
        if (r.ok) out.push(f);
      } catch (e) { /* not offered */ }
    }
    return out;
  }
  async function showExports(id) {
    const url = (f) => API.withToken(`/api/runs/${id}/samples?format=${f}`);
    $("run-csv").href = url("csv"); $("run-csv").download = `run-${id}.csv`;
    const have = await formats();
    page.formats = have;
    for (const f of ["parquet", "npz"]) {
      const a = $("run-" + f);
      a.hidden = !have.includes(f);
      a.href = url(f); a.download = `run-${id}.${f}`;
    }
  }

  // -- loading -------------------------------------------------------------------------------------------
  let loadSeq = 0;
  async function load(id) {
    const seq = ++loadSeq;
    const r = await API.request("GET", `/api/runs/${id}`);
    if (seq !== loadSeq) return;
    if (!r.ok) {
      page.error = API.message(r.data, "HTTP " + r.status);
      $("run-view-id").textContent = id;
      $("run-view-summary").textContent = "cannot load: " + page.error;
      return;
    }
    run = r.data;
    const count = Number(run.samples || run.ticks || 0);
    const every = Math.max(1, Math.ceil(count / MAX_POINTS));
    const s = await API.request("GET", `/api/runs/${id}/samples?every=${every}`);
    if (seq !== loadSeq) return;
    data = s.ok ? s.data.samples : { t: [] };
    page.id = id; page.run = run; page.every = every; page.points = (data.t || []).length;
    page.error = null; page.loaded++;
    S.runView = { id, step_metrics: run.step_metrics || [], events: (run.events || []).filter((e) => e.kind !== "end") };
    renderText();
    showExports(id);
    if (router.page === "run" && router.route.id === id) draw();
    else page.stale = true;
  }

  function renderText() {
    const id = page.id;
    $("run-view-id").textContent = id;
    $("run-view-summary").textContent = `${run.controller} · ${run.plant} · ${run.rig || "sim"} · ${run.status}` +
      (run.plan ? ` · plan of ${run.plan.steps.length} steps, ${run.plan.duration} s` : ` · θ* ${num(run.setpoint && run.setpoint.theta)}`) +
      (run.duration ? ` · ${num(run.duration)} s` : "") + (run.error ? ` · ${run.error}` : "");
    $("run-prev").href = `#/runs/${Math.max(1, id - 1)}`; $("run-next").href = `#/runs/${id + 1}`;
    const evs = run.events || [];
    $("run-view-events").textContent = evs.length
      ? "events: " + evs.map((e) => `${labelOf(e)} at ${e.t === null || e.t === undefined ? "start" : num(e.t) + " s"}`).join(" · ")
      : "events: none stored";
    stepTable(run.step_metrics || []);
    metricsTable(run.metrics || {});
    $("run-tags").value = (run.tags || []).join(", ");
    $("run-notes").value = run.notes || "";
    $("run-save-msg").textContent = "";
    provenance(run);
    showIdentify((run.events || []).filter((e) => e.kind === "identify").pop());
  }
  // the run's last identification (softpneu identify, POST /api/runs/{id}/identify): estimate, 95 % interval,
  // its method and the coverage check, one line under the events
  function showIdentify(ev) {
    let p = $("run-view-identify");
    if (!p) { p = document.createElement("p"); p.id = "run-view-identify"; p.className = "muted"; $("run-view-events").after(p); }
    const d = ev && ev.data, g = (v) => (typeof v === "number" ? v.toExponential(4) : "–");
    p.textContent = !d ? "" : `identify: ${d.status} · ` + (d.estimates || []).map((e) => `${e.name} ${g(e.estimate)} `
      + (e.interval ? `[${g(e.interval[0])}, ${g(e.interval[1])}]` : "(no interval)")).join(" · ")
      + ` · ${d.interval_method || ""} · coverage check ${d.coverage && d.coverage.applies ? "applies" : "does not apply"}`;
  }
  function labelOf(e) { return (LABEL[e.kind] || ((x) => x.kind))(e).trim(); }
  function cell(tr, text, tag, cls) {
    const td = document.createElement(tag || "td");
    td.textContent = text;
    if (cls) td.className = cls;
    tr.appendChild(td);
  }
  function stepTable(rows) {
    const keys = [];
    for (const m of rows) for (const k of Object.keys(m)) if (!["step", "at", "kind"].includes(k) && !keys.includes(k)) keys.push(k);
    const t = $("step-metrics");
    const head = t.querySelector("thead"), body = t.querySelector("tbody");
    head.replaceChildren(); body.replaceChildren();
    const hr = document.createElement("tr");
    for (const h of ["step", "at (s)", "kind"].concat(keys)) cell(hr, h, "th");
    head.appendChild(hr);
    for (const m of rows) {
      const tr = document.createElement("tr");
      tr.dataset.step = m.step;
      cell(tr, String(m.step)); cell(tr, num(m.at), "td", "num"); cell(tr, m.kind);
      for (const k of keys) cell(tr, num(m[k]), "td", "num");
      body.appendChild(tr);
    }
    if (!rows.length) { const tr = document.createElement("tr"); cell(tr, "(no plan: no per-step metrics)", "td", "muted"); body.appendChild(tr); }
  }
  function metricsTable(m) {
    const body = $("run-metrics").querySelector("tbody");
    body.replaceChildren();
    const entries = Object.entries(m).filter(([, v]) => typeof v !== "object" || v === null);
    for (const [k, v] of entries) {
      const tr = document.createElement("tr");
      tr.dataset.name = k;
      cell(tr, k, "th"); cell(tr, num(v), "td", "num");
      body.appendChild(tr);
    }
    if (!entries.length) { const tr = document.createElement("tr"); cell(tr, "(none stored)", "td", "muted"); body.appendChild(tr); }
  }
  // provenance and the run's settings, as a definition list (nested values flattened to a.b)
  function provenance(r) {
    const dl = $("run-provenance");
    dl.replaceChildren();
    const rows = [];
    const add = (k, v) => { if (v !== undefined && v !== null && v !== "") rows.push([k, v]); };
    add("created", (r.created || "").replace("T", " ").slice(0, 19) + " UTC");
    add("gains", Object.entries(r.gains || {}).map(([k, v]) => `${k}=${num(v)}`).join(", "));
    add("rate", r.rate ? `${r.rate} Hz` : null);
    add("preset", r.preset);
    add("experiment", r.experiment_id ? `experiment ${r.experiment_id}, trial ${r.trial ?? "– (rest)"}` : null);
    const p = r.provenance || {};
    for (const [k, v] of Object.entries(p)) {
      if (v && typeof v === "object") {
        add(k, Object.entries(v).map(([a, b]) => `${a}: ${b === true ? "yes" : b === false ? "no" : typeof b === "string" && b.length > 12 && a === "commit" ? b.slice(0, 12) : b}`).join(", "));
      } else add(k, String(v));
    }
    const timing = r.timing || {};
    if (timing.clock) add("clock", `${timing.clock}, loop ${timing.loop || "–"}` + (timing.lateness_ms ? `, lateness p99 ${num(timing.lateness_ms.p99)} ms` : ""));
    for (const [k, v] of rows) {
      const dt = document.createElement("dt"); dt.textContent = k;
      const dd = document.createElement("dd"); dd.textContent = v;
      dl.append(dt, dd);
    }
    page.provenance = rows;
  }

  // -- plots: one cursor, one zoom, the events as marks ------------------------------------------------------
  function groups(chs) {
    const base = (S.meta && S.meta.channels) || [];
    const g = [
      { title: "θ, θ* (rad)", series: ["theta", "theta_ref"].filter((c) => chs.includes(c)) },
      { title: "γ, γ* (rad)", series: run.plant === "spatial" ? ["gamma", "gamma_ref"].filter((c) => chs.includes(c)) : [] },
      { title: "pressure (bar)", series: chs.filter((c) => /^P\d+$/.test(c)) },
      { title: "commands", series: chs.filter((c) => /^u\d+$/.test(c)) },
      { title: "estimates", series: chs.filter((c) => c !== "t" && base.length && !base.includes(c)) },
    ];
    return g.filter((x) => x.series.length);
  }
  function marks() {
    const t0 = data.t.length ? data.t[0] : 0;
    return (run.events || []).map((e) => ({ t: e.t === null || e.t === undefined ? t0 : e.t, kind: e.kind, label: labelOf(e) }));
  }
  // a uPlot plugin drawing every event as a vertical line with its label (labels on the first plot only,
  // staggered so that marks close together stay readable)
  function markPlugin(list, labelled) {
    return {
      hooks: {
        draw: [(u) => {
          const ctx = u.ctx;
          const { top, height } = u.bbox;
          const dpr = window.devicePixelRatio || 1;
          ctx.save();
          ctx.font = `${10 * dpr}px system-ui, sans-serif`;
          ctx.textBaseline = "top";
          let lastX = -1e9, row = 0;
          list.forEach((m) => {
            const x = Math.round(u.valToPos(m.t, "x", true));
            if (x < u.bbox.left - 1 || x > u.bbox.left + u.bbox.width + 1) return;
            ctx.strokeStyle = COLOR[m.kind] || router.theme().mark;
            ctx.lineWidth = dpr;
            ctx.setLineDash(m.kind === "step" || m.kind === "setpoint" ? [4 * dpr, 3 * dpr] : []);
            ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
            if (labelled) {
              row = x - lastX < 90 * dpr ? (row + 1) % 4 : 0;
              lastX = x;
              ctx.fillStyle = COLOR[m.kind] || router.theme().mark;
              ctx.fillText(m.label, x + 3 * dpr, top + 2 * dpr + row * 11 * dpr);
            }
          });
          ctx.restore();
        }],
      },
    };
  }
  function draw() {
    page.stale = false;
    for (const p of plots) p.destroy();
    plots = [];
    const box = $("run-plots");
    box.replaceChildren();
    if (!run || !data) return;
    const chs = Object.keys(data);
    const gs = groups(chs);
    const list = marks();
    page.marks = list;
    const width = Math.max(300, (box.clientWidth || 500) - 4);
    const avail = window.innerHeight - box.getBoundingClientRect().top - 40;
    const height = Math.max(110, Math.min(220, Math.floor(avail / Math.max(1, gs.length)) - 8));
    const colors = S.COLORS || ["#1565c0", "#c62828", "#2e7d32", "#ef6c00"];
    gs.forEach((g, gi) => {
      const el = document.createElement("div");
      el.className = "plot"; el.dataset.group = g.series.join(",");
      box.appendChild(el);
      const u = new uPlot({
        width, height: height + (gi === gs.length - 1 ? 22 : 0),
        scales: { x: { time: false } },
        axes: router.axes("t (s)", g.title, gi !== gs.length - 1),
        legend: { show: false },
        cursor: { sync: { key: SYNC, setSeries: false }, drag: { x: true, y: false, setScale: true } },
        plugins: [markPlugin(list, gi === 0)],
        series: [{ label: "t" }].concat(g.series.map((c, i) => ({
          label: c, stroke: colors[i % colors.length], width: 1.3, dash: /_ref$/.test(c) ? [6, 4] : undefined,
        }))),
        hooks: {
          setScale: [(self, key) => { if (key === "x") zoomed(self); }],
          setCursor: [(self) => cursorMoved(self)],
        },
      }, [data.t].concat(g.series.map((c) => data[c])), el);
      plots.push(u);
    });
    page.plots = gs.map((g) => g.series);
    page.drawn++;
    page.zoom = data.t.length ? [data.t[0], data.t[data.t.length - 1]] : null;
    // the 3D view replays this run from its start; the cursor moves it
    if (S.replayRun) {
      S.replayRun({ id: page.id, rate: run.rate }, data.t, data.theta || data.t.map(() => 0));
    }
  }
  // one zoom for all: a drag (or double-click) on one plot sets the others' x range
  function zoomed(u) {
    if (syncing) return;
    const { min, max } = u.scales.x;
    syncing = true;
    try { for (const p of plots) if (p !== u) p.setScale("x", { min, max }); } finally { syncing = false; }
    page.zoom = [min, max];
  }
  // the cursor's time drives the 3D replay (the sample at or before it; the page's copy of θ is read back)
  let replayTimer = null;
  function cursorMoved(u) {
    const idx = u.cursor.idx;
    if (idx === null || idx === undefined || !data || !data.t.length) return;
    const t = data.t[idx];
    page.cursor = { idx, t };
    const shown = page.plots.flat().slice(0, 8).map((c) => `${c} ${Number(data[c][idx]).toFixed(3)}`);
    $("run-cursor").textContent = `t = ${t.toFixed(3)} s · ` + shown.join(" · ");
    page.replay = { t, theta: data.theta ? data.theta[idx] : null };
    clearTimeout(replayTimer);
    replayTimer = setTimeout(() => { if (S.replayAt) S.replayAt(t); }, 15);
  }
  function resetZoom() {
    if (!data || !data.t.length || !plots.length) return;
    plots[0].setScale("x", { min: data.t[0], max: data.t[data.t.length - 1] });
  }

  // -- tags and notes ----------------------------------------------------------------------------------
  async function save() {
    if (page.id == null) return;
    const body = { tags: $("run-tags").value.split(",").map((x) => x.trim()).filter((x) => x), notes: $("run-notes").value };
    const r = await API.request("PATCH", `/api/runs/${page.id}`, body);
    const msg = $("run-save-msg");
    if (!r.ok) { msg.textContent = API.message(r.data, "HTTP " + r.status); msg.className = "err"; return; }
    run.tags = r.data.tags; run.notes = r.data.notes;
    $("run-tags").value = (run.tags || []).join(", ");
    msg.className = "muted"; msg.textContent = "saved";
    page.saved++;
  }

  router.on("run", (route) => {
    if (route.id !== page.id || page.error) load(route.id);
    else if (page.stale || !plots.length) draw();
    else if (S.replayRun && data) S.replayRun({ id: page.id, rate: run.rate }, data.t, data.theta || data.t.map(() => 0));
  });
  window.addEventListener("resize", () => {
    if (router.page === "run" && plots.length) {
      const w = Math.max(300, ($("run-plots").clientWidth || 500) - 4);
      for (const p of plots) p.setSize({ width: w, height: p.height });
    }
  });
  $("run-save").addEventListener("click", save);
  $("run-zoom-reset").addEventListener("click", resetZoom);
  window.softpneuRunPage = { load, draw, save, resetZoom, state: page };
})();
