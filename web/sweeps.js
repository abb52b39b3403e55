// The panel's sweeps section (docs/panel.md, "Sweeps"): the stored sweeps with their progress, and for
// the chosen one the server's heat map of a metric over two swept axes and the distribution of a
// metric per controller (GET /api/sweeps/{id}/heatmap.png, /distribution.png). Plain script, no build.
(function () {
  "use strict";
  const $ = (id) => document.getElementById(id);
  const state = { sweeps: [], selected: null, axes: [], metrics: [], images: {} };
  window.softpneuSweeps = state;

  const API = window.softpneuApi;  // web/api.js

  async function api(path) {
    const r = await API.request("GET", path);
    if (!r.ok) throw new Error(API.message(r.data, "HTTP " + r.status));
    return r.data;
  }

  function cell(text) {
    const td = document.createElement("td");
    td.textContent = text;
    return td;
  }

  async function refresh() {
    try {
      const answer = await api("/api/sweeps?limit=50");
      state.sweeps = answer.sweeps || [];
    } catch (e) {
      $("sweeps-message").textContent = "cannot list sweeps: " + e.message;
      return;
    }
    const body = $("sweeps").querySelector("tbody");
    body.replaceChildren();
    for (const s of state.sweeps) {
      const tr = document.createElement("tr");
      tr.dataset.id = s.id;
      const axes = (s.spec.axes || []).map((a) => a.name).join(", ");
      const ctrl = [].concat(s.spec.controller).join(", ");
      [s.id, s.name || "", s.status, `${s.done}/${s.total}` + (s.failed ? ` (${s.failed} failed)` : ""),
        ctrl, s.spec.method, axes, (s.created || "").slice(0, 19).replace("T", " ")]
        .forEach((v) => tr.appendChild(cell(String(v))));
      const td = document.createElement("td");
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = "plots";
      b.className = "sweep-plots";
      b.addEventListener("click", () => select(s.id));
      td.appendChild(b);
      tr.appendChild(td);
      if (state.selected === s.id) tr.classList.add("selected");
      body.appendChild(tr);
    }
    $("sweeps-message").textContent = state.sweeps.length ? "" : "no sweeps yet (softpneu sweep, POST /api/sweeps)";
  }

  function fill(select, values, preferred) {
    select.replaceChildren();
    for (const v of values) {
      const o = document.createElement("option");
      o.value = o.textContent = v;
      select.appendChild(o);
    }
    const pick = preferred.find((p) => values.includes(p));
    if (pick !== undefined) select.value = pick;
  }

  async function select(id) {
    let sweep;
    try {
      sweep = await api(`/api/sweeps/${id}?points=true&limit=1`);
    } catch (e) {
      $("sweeps-message").textContent = e.message;
      return;
    }
    state.selected = id;
    state.axes = (sweep.design.axes || []).map((a) => a.name).filter((n) => n !== "controller");
    const point = (sweep.points || []).find((p) => p.metrics) || {};
    state.metrics = Object.keys(point.metrics || {});
    fill($("sweep-x"), state.axes, [state.axes[0]]);
    fill($("sweep-y"), state.axes, [state.axes[1], state.axes[0]]);
    fill($("sweep-metric"), state.metrics, ["theta_vibration"]);
    fill($("sweep-dist-metric"), state.metrics, ["theta_settling_time"]);
    $("sweep-title").textContent = `sweep ${id}` + (sweep.name ? ` (${sweep.name})` : "");
    $("sweep-plots").hidden = false;
    for (const tr of $("sweeps").querySelectorAll("tbody tr")) tr.classList.toggle("selected", tr.dataset.id == id);
    draw();
  }

  function image(img, err, url) {
    // an <img> cannot read a 422's message: fetch it, show the PNG as a blob or the server's message
    err.textContent = "";
    return fetch(url, { headers: API.headers(false) }).then(async (r) => {
      if (!r.ok) {
        const body = await r.json().catch(() => null);
        err.textContent = API.message(body, r.statusText);
        img.hidden = true;
        state.images[img.id] = { error: err.textContent };
        return;
      }
      const blob = await r.blob();
      if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
      await new Promise((done) => { img.onload = done; img.src = URL.createObjectURL(blob); });
      img.hidden = false;
      state.images[img.id] = { url, width: img.naturalWidth, height: img.naturalHeight };
    });
  }

  function draw() {
    const id = state.selected;
    if (id === null) return;
    const q = new URLSearchParams({ x: $("sweep-x").value, y: $("sweep-y").value, metric: $("sweep-metric").value });
    const jobs = [];
    if (state.axes.length >= 2) {
      jobs.push(image($("sweep-heatmap"), $("sweep-heatmap-error"), `/api/sweeps/${id}/heatmap.png?${q}`));
    } else {
      $("sweep-heatmap").hidden = true;
      $("sweep-heatmap-error").textContent = "a heat map needs two swept axes";
    }
    const d = new URLSearchParams({ metric: $("sweep-dist-metric").value });
    jobs.push(image($("sweep-distribution"), $("sweep-distribution-error"), `/api/sweeps/${id}/distribution.png?${d}`));
    return Promise.all(jobs);
  }

  window.addEventListener("DOMContentLoaded", () => {
    $("refresh-sweeps").addEventListener("click", refresh);
    for (const s of ["sweep-x", "sweep-y", "sweep-metric", "sweep-dist-metric"]) $(s).addEventListener("change", draw);
    refresh();
  });
  state.refresh = refresh;
  state.select = select;
})();
