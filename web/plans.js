// The panel's plan editor (docs/panel.md, "Plans"; the plan's shape: docs/plans.md): a table of steps
// (kind, time, values; add and remove rows), the plan's duration, import and export of the plan JSON,
// and the server's 422 shown at the offending row and field. Loaded before app.js, which sends
// read().plan in place of setpoint and duration when "run the plan" is ticked. Plain script, no build:
// window.softpneuPlan.
(function () {
  "use strict";
  const $ = (id) => document.getElementById(id);

  // Per kind, the values a row edits: key (the path in the step), label, an input type. Blank optional
  // values are left out of the step (the plan keeps what is in force).
  const FIELDS = {
    setpoint: [
      { key: "setpoint.theta", label: "θ*", required: true },
      { key: "setpoint.gamma", label: "γ*" },
      { key: "ramp", label: "ramp (s)" },
    ],
    sine: [
      { key: "sine.axis", label: "axis", choices: ["theta", "gamma"] },
      { key: "sine.amplitude", label: "amplitude", required: true },
      { key: "sine.frequency", label: "frequency (Hz)", required: true },
      { key: "sine.until", label: "until (s)", required: true },
    ],
    disturbances: [
      { key: "disturbances.f0", label: "f0" },
      { key: "disturbances.tip_mass", label: "tip mass" },
    ],
  };
  const KINDS = Object.keys(FIELDS);

  // rows: [{kind, at, values: {key: text}, extra: {...}}]; extra keeps what the table does not edit
  // (an imported disturbance's sigma_amp, ...), so export gives back what was imported.
  const state = { rows: [], suspenders: [], errors: [], exported: null, imported: 0 };
  window.softpneuPlan = state;

  function kindOf(step) {
    return KINDS.find((k) => k in step) || "setpoint";
  }
  function get(obj, path) {
    return path.split(".").reduce((o, k) => (o && typeof o === "object" ? o[k] : undefined), obj);
  }

  function addRow(row) {
    state.rows.push(row || { kind: "setpoint", at: state.rows.length ? "" : "0", values: {}, extra: {} });
    render();
  }
  function removeRow(i) {
    state.rows.splice(i, 1);
    render();
  }

  function render() {
    const tb = $("plan-steps").querySelector("tbody");
    tb.innerHTML = "";
    state.rows.forEach((row, i) => {
      const tr = document.createElement("tr");
      tr.dataset.step = i;
      const idx = document.createElement("td");
      idx.textContent = i;
      tr.appendChild(idx);
      // kind
      const kt = document.createElement("td");
      const ks = document.createElement("select");
      ks.className = "plan-kind";
      ks.setAttribute("aria-label", `step ${i} kind`);
      for (const k of KINDS) ks.add(new Option(k, k));
      ks.value = row.kind;
      ks.addEventListener("change", () => { row.kind = ks.value; row.values = {}; row.extra = {}; render(); });
      kt.appendChild(ks);
      tr.appendChild(kt);
      // time
      const at = document.createElement("td");
      at.appendChild(input(row, "at", "at", `step ${i} at (s)`, (v) => { row.at = v; }, row.at));
      tr.appendChild(at);
      // values
      const vt = document.createElement("td");
      vt.className = "plan-values";
      for (const f of FIELDS[row.kind]) {
        const lab = document.createElement("label");
        lab.textContent = f.label + " ";
        let el;
        if (f.choices) {
          el = document.createElement("select");
          for (const c of f.choices) el.add(new Option(c, c));
          el.value = row.values[f.key] || f.choices[0];
          row.values[f.key] = el.value;
          el.addEventListener("change", () => { row.values[f.key] = el.value; });
          el.dataset.key = f.key;
          el.className = "plan-value";
        } else {
          el = input(row, f.key, f.key, `step ${i} ${f.key}`, (v) => { row.values[f.key] = v; }, row.values[f.key] || "");
        }
        lab.appendChild(el);
        vt.appendChild(lab);
      }
      tr.appendChild(vt);
      const err = document.createElement("td");
      err.className = "err plan-err";
      tr.appendChild(err);
      const rm = document.createElement("td");
      const b = document.createElement("button");
      b.type = "button"; b.className = "plan-remove"; b.textContent = "remove"; b.title = `remove step ${i}`;
      b.addEventListener("click", () => removeRow(i));
      rm.appendChild(b);
      tr.appendChild(rm);
      tb.appendChild(tr);
    });
    $("plan-count").textContent = `${state.rows.length} step${state.rows.length === 1 ? "" : "s"}` +
      (state.suspenders.length ? `, ${state.suspenders.length} suspender${state.suspenders.length === 1 ? "" : "s"} (from the imported JSON)` : "");
  }
  function input(row, key, cls, label, set, value) {
    const el = document.createElement("input");
    el.type = "number"; el.step = "any"; el.className = "plan-value"; el.dataset.key = key;
    el.setAttribute("aria-label", label);
    el.value = value === undefined ? "" : value;
    el.addEventListener("input", () => set(el.value));
    return el;
  }

  // -- errors at their row ------------------------------------------------------------------------------
  function clearErrors() {
    state.errors = [];
    $("err-plan").textContent = "";
    document.querySelectorAll("#plan-steps .plan-err").forEach((e) => { e.textContent = ""; });
    document.querySelectorAll("#plan-steps .invalid").forEach((e) => e.classList.remove("invalid"));
    $("plan-duration").classList.remove("invalid");
  }
  // loc inside the plan, e.g. ["steps", 2, "setpoint", "theta"] or ["duration"] or ["suspenders", 0, "channel"]
  function showError(loc, msg) {
    state.errors.push({ loc, msg });
    if (loc[0] === "steps" && typeof loc[1] === "number") {
      const tr = document.querySelector(`#plan-steps tbody tr[data-step="${loc[1]}"]`);
      if (tr) {
        const key = loc.slice(2).join(".");
        const cell = tr.querySelector(".plan-err");
        cell.textContent = (cell.textContent ? cell.textContent + "; " : "") + (key ? key + ": " : "") + msg;
        const el = key && [...tr.querySelectorAll(".plan-value")].find((e) => e.dataset.key === key || key.startsWith(e.dataset.key + "."));
        if (el) el.classList.add("invalid");
        tr.classList.add("invalid");
        return;
      }
    }
    if (loc[0] === "duration") $("plan-duration").classList.add("invalid");
    const box = $("err-plan");
    box.textContent = (box.textContent ? box.textContent + "; " : "") + `plan.${loc.join(".")}: ${msg}`;
  }

  // -- the plan as JSON -----------------------------------------------------------------------------------
  function set(obj, path, v) {
    const ks = path.split(".");
    let o = obj;
    for (const k of ks.slice(0, -1)) o = o[k] = o[k] && typeof o[k] === "object" ? o[k] : {};
    o[ks[ks.length - 1]] = v;
  }
  function number(text) {
    const t = String(text === undefined ? "" : text).trim();
    return t === "" ? null : Number(t);
  }
  // {plan, bad: [[loc, msg]]}: nothing half-valid is sent (the server checks reachability and the rest)
  function read() {
    const bad = [];
    const duration = number($("plan-duration").value);
    if (duration === null || !Number.isFinite(duration) || duration <= 0) bad.push([["duration"], "must be a number > 0"]);
    if (!state.rows.length) bad.push([["steps"], "add at least one step"]);
    const steps = state.rows.map((row, i) => {
      const step = JSON.parse(JSON.stringify(row.extra || {}));
      for (const k of KINDS) if (k !== row.kind) delete step[k];
      const at = number(row.at);
      if (at === null || !Number.isFinite(at)) bad.push([["steps", i, "at"], "must be a finite number"]);
      step.at = at;
      for (const f of FIELDS[row.kind]) {
        const raw = row.values[f.key];
        if (f.choices) { set(step, f.key, raw || f.choices[0]); continue; }
        const v = number(raw);
        if (v === null) {
          if (f.required) bad.push([["steps", i].concat(f.key.split(".")), "must be a finite number"]);
          else {
            const parent = get(step, f.key.split(".").slice(0, -1).join("."));
            if (parent && typeof parent === "object") delete parent[f.key.split(".").pop()];
            else if (!f.key.includes(".")) delete step[f.key];
          }
          continue;
        }
        if (!Number.isFinite(v)) bad.push([["steps", i].concat(f.key.split(".")), "must be a finite number"]);
        set(step, f.key, v);
      }
      if (!(row.kind in step)) step[row.kind] = {};
      return step;
    });
    const plan = { duration, steps };
    if (state.suspenders.length) plan.suspenders = state.suspenders;
    return { plan, bad };
  }
  // Fill the table from a plan object (import); a plan that is not one is refused with a message.
  function load(plan) {
    if (!plan || typeof plan !== "object" || !Array.isArray(plan.steps)) throw new Error("not a plan: it needs \"steps\", a list");
    state.rows = plan.steps.map((s) => {
      const kind = kindOf(s || {});
      const values = {};
      for (const f of FIELDS[kind]) {
        const v = get(s, f.key);
        if (v !== undefined && v !== null) values[f.key] = String(v);
      }
      const extra = JSON.parse(JSON.stringify(s || {}));
      return { kind, at: s && s.at !== undefined ? String(s.at) : "", values, extra };
    });
    state.suspenders = Array.isArray(plan.suspenders) ? plan.suspenders : [];
    $("plan-duration").value = plan.duration === undefined ? "" : plan.duration;
    state.imported++;
    clearErrors();
    render();
  }
  function exportJson() {
    const { plan } = read();
    const text = JSON.stringify(plan, null, 2) + "\n";
    state.exported = text;
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([text], { type: "application/json" }));
    a.download = "plan.json";
    document.body.appendChild(a);
    a.click();
    setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
  }
  async function importFile(ev) {
    const file = ev.target.files && ev.target.files[0];
    if (!file) return;
    clearErrors();
    try {
      load(JSON.parse(await file.text()));
    } catch (e) {
      $("err-plan").textContent = `cannot import ${file.name}: ${e.message}`;
    }
    ev.target.value = "";
  }

  function init() {
    $("plan-add").addEventListener("click", () => addRow());
    $("plan-export").addEventListener("click", exportJson);
    $("plan-import").addEventListener("change", importFile);
    // a plan to start from: the setpoint of the form at 0 s
    load({ duration: 10, steps: [{ at: 0, setpoint: { theta: 0.3 } }] });
    state.imported = 0;
  }

  Object.assign(state, { read, load, showError, clearErrors, addRow, removeRow, exportJson });
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
