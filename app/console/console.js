// The BFD console: a few views over the public API, with the key the person signs in with.
// Server data goes into the page as text only (textContent), never as markup.
"use strict";

const KEY_SLOT = "bfd.api-key"; // sessionStorage: this tab only, never a cookie or a URL
const FLASH_SLOT = "bfd.flash"; // why the last page signed out, for the fresh one to say
const PAGE_SIZE = 20;
const $ = (id) => document.getElementById(id);
const state = { me: null, page: 0, name: "", bridge: null, answer: null, verify: null, polling: null };

class ApiError extends Error {
  constructor(status, body) {
    super(errorText(status, body));
    this.status = status;
    this.body = body;
  }
}

// the server's error as it sent it: its detail, then each field error it lists
function errorText(status, body) {
  if (body && typeof body === "object") {
    const lines = [typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail)];
    for (const e of body.errors || []) {
      const where = e.field || (Array.isArray(e.loc) ? e.loc.join(".") : e.row !== undefined ? `row ${e.row}` : "");
      lines.push(`${where ? where + ": " : ""}${e.detail || e.msg || JSON.stringify(e)}`);
    }
    return `${status}: ${lines.join("\n")}`;
  }
  return `${status}: ${body || "no answer"}`;
}

async function api(method, path, body) {
  const headers = { "X-API-Key": sessionStorage.getItem(KEY_SLOT) || "" };
  let payload;
  if (body instanceof FormData) payload = body;
  else if (body !== undefined) { headers["Content-Type"] = "application/json"; payload = JSON.stringify(body); }
  let response;
  try {
    response = await fetch(path, { method, headers, body: payload, credentials: "omit", cache: "no-store" });
  } catch (e) {
    throw new ApiError(0, `the server did not answer (${e.message})`);
  }
  const text = await response.text();
  let data = text;
  try { data = text ? JSON.parse(text) : null; } catch (_) { /* not JSON: keep the text */ }
  if (!response.ok) {
    if (response.status === 401) signOut(errorText(401, data));
    throw new ApiError(response.status, data);
  }
  return data;
}

function flash(message) {
  const el = $("flash");
  el.textContent = message || "";
  el.hidden = !message;
}

function cell(row, text, cls) {
  const td = document.createElement("td");
  td.textContent = text === null || text === undefined ? "—" : String(text);
  if (cls) td.className = cls;
  row.append(td);
  return td;
}

const num = (v, digits) => (v === null || v === undefined ? "—" : Number(v).toFixed(digits));
const when = (t) => (t ? new Date(t).toLocaleString() : "—");
function bytes(n) {
  if (n < 1024) return `${n} B`;
  const units = ["KiB", "MiB", "GiB"];
  let i = -1;
  do { n /= 1024; i++; } while (n >= 1024 && i < units.length - 1);
  return `${n.toFixed(1)} ${units[i]}`;
}

// ---- signing in -------------------------------------------------------------------------------

async function signIn(key) {
  sessionStorage.setItem(KEY_SLOT, key);
  try {
    state.me = await api("GET", "/v1/me");
  } catch (e) {
    sessionStorage.removeItem(KEY_SLOT);
    state.me = null;
    throw e;
  }
}

// Signing out (or a key refused) reloads the page: nothing the last person saw (a key just
// created, a table, a plot) stays in the document for the next one.
function signOut(message) {
  sessionStorage.removeItem(KEY_SLOT);
  if (message) sessionStorage.setItem(FLASH_SLOT, message);
  location.replace(location.pathname);
}

function applyRole() {
  const admin = state.me && state.me.role === "admin";
  // admin controls are not rendered for a client key (the API refuses them anyway: 403)
  for (const el of document.querySelectorAll("[data-admin]")) el.hidden = !admin;
  $("who").textContent = state.me ? `Signed in with ${state.me.role === "admin" ? "an admin" : "a client"} key` : "";
}

function show(view) {
  for (const id of ["signin", "bridges", "bridge", "keys"]) $(id).hidden = id !== view;
  $("nav").hidden = view === "signin";
  applyRole();
}

// ---- bridges ---------------------------------------------------------------------------------

async function showBridges() {
  show("bridges");
  const query = new URLSearchParams({ limit: PAGE_SIZE, offset: state.page * PAGE_SIZE });
  if (state.name) query.set("name", state.name);
  const page = await api("GET", `/v1/bridges?${query}`);
  const rows = page.items.map((b) => {
    const tr = document.createElement("tr");
    const link = document.createElement("a");
    link.href = `#/bridges/${encodeURIComponent(b.id)}`;
    link.textContent = b.name;
    const name = document.createElement("td");
    name.append(link);
    tr.append(name);
    cell(tr, num(b.span_m, 2), "n");
    cell(tr, num(b.first_frequency_hz, 2), "n");
    cell(tr, b.profile ? `v${b.profile.version}` : "none");
    cell(tr, b.external_id);
    return tr;
  });
  $("bridge-rows").replaceChildren(...rows);
  const pages = Math.max(1, Math.ceil(page.total / PAGE_SIZE));
  $("page-info").textContent = `Page ${state.page + 1} of ${pages} (${page.total} bridges)`;
  $("prev-page").disabled = state.page === 0;
  $("next-page").disabled = state.page + 1 >= pages;
}

async function showBridge(id) {
  show("bridge");
  const [bridge, versions, vehicles] = await Promise.all([
    api("GET", `/v1/bridges/${encodeURIComponent(id)}`),
    api("GET", `/v1/bridges/${encodeURIComponent(id)}/profiles`),
    api("GET", "/v1/vehicles?limit=500"),
  ]);
  state.bridge = bridge;
  $("bridge-title").textContent = bridge.name;
  const params = [
    ["Id", bridge.id],
    ["Inventory number", bridge.external_id],
    ["Span", `${bridge.span_m} m`],
    ["First natural frequency", bridge.first_frequency_hz === null ? null : `${bridge.first_frequency_hz} Hz`],
    ["Mass per length", `${bridge.mass_per_length_kg_m} kg/m`],
    ["Damping ratio", bridge.damping_ratio],
    ["Modes", bridge.n_modes],
    ["Speed band", bridge.speed_band_kmh ? `${bridge.speed_band_kmh.min}–${bridge.speed_band_kmh.max} km/h` : null],
    ["Road", bridge.location ? bridge.location.road : null],
  ];
  $("bridge-params").replaceChildren(
    ...params.flatMap(([k, v]) => {
      const dt = document.createElement("dt"), dd = document.createElement("dd");
      dt.textContent = k;
      dd.textContent = v === null || v === undefined ? "—" : String(v);
      return [dt, dd];
    }),
  );
  const select = $("vehicle");
  const chosen = select.value;
  select.replaceChildren(
    ...vehicles.items.map((v) => {
      const option = document.createElement("option");
      option.value = v.id;
      option.textContent = v.name && v.name !== v.id ? `${v.name} (${v.id})` : v.id;
      return option;
    }),
  );
  if ([...select.options].some((o) => o.value === chosen)) select.value = chosen;
  else if ([...select.options].some((o) => o.value === "harris2007-5axle")) select.value = "harris2007-5axle";
  const band = bridge.speed_band_kmh || { min: 60, max: 120 };
  $("pc-speed-min").value = band.min;
  $("pc-speed-max").value = band.max;
  if (!$("speed").value) $("speed").value = Math.round((band.min + band.max) / 2);
  $("upload-result").textContent = "";
  $("job").hidden = true;
  state.answer = state.verify = null;
  drawAnswer();
  renderVersions(versions.items);
  await Promise.all([drawProfile(versions.items[0]), showSets()]);
}

function renderVersions(items) {
  $("profile-rows").replaceChildren(
    ...items.map((p) => {
      const tr = document.createElement("tr");
      cell(tr, `v${p.version}`);
      cell(tr, num(p.x0_m, 2), "n");
      cell(tr, num(p.end_m, 2), "n");
      cell(tr, p.dx_m, "n");
      cell(tr, p.n_samples, "n");
      cell(tr, p.source);
      cell(tr, when(p.created_at));
      return tr;
    }),
  );
}

async function drawProfile(newest) {
  const box = $("profile-plot");
  const bridge = state.bridge;
  if (!newest) {
    box.setAttribute("aria-label", "Road profile: none stored");
    box.replaceChildren(document.createTextNode("No profile stored yet."));
    return;
  }
  // the outline (each stretch's lowest and highest sample), not a million samples for 700 pixels
  const p = await api("GET", `/v1/bridges/${encodeURIComponent(bridge.id)}/profiles/${newest.version}/outline?points=3000`);
  const dx = p.x_m, dy = p.elevation_m.map((e) => e * 1000);
  const end = p.end_m;
  const bands = [];
  if (p.x0_m < 0) bands.push({ x0: p.x0_m, x1: Math.min(0, end), cls: "approach", label: "approach" });
  bands.push({ x0: Math.max(0, p.x0_m), x1: Math.min(bridge.span_m, end), cls: "deck", label: "deck" });
  box.setAttribute(
    "aria-label",
    `Road profile: version ${p.version}, elevation against distance from ${num(p.x0_m, 1)} m to ${num(end, 1)} m, ` +
      `the deck from 0 to ${bridge.span_m} m marked, the approach shaded`,
  );
  bfdPlot.plot(box, {
    xLabel: "distance along the road from the deck's start (m)",
    yLabel: "elevation (mm)",
    series: [{ x: dx, y: dy, kind: "line", cls: "profile" }],
    bands,
  });
}

async function showSets() {
  const sets = await api("GET", `/v1/bridges/${encodeURIComponent(state.bridge.id)}/response-sets`);
  $("set-rows").replaceChildren(
    ...sets.items.map((s) => {
      const tr = document.createElement("tr");
      cell(tr, s.vehicle_id);
      cell(tr, `${s.speed_kmh[0]}–${s.speed_kmh[1]} (${s.n_speeds} nodes)`);
      cell(tr, `${s.damping_kns_m[0]}–${s.damping_kns_m[1]} (${s.n_dampings} nodes)`);
      cell(tr, s.approach_m, "n");
      cell(tr, `${s.blocks_stored} of ${s.n_blocks}`, "n");
      cell(tr, bytes(s.stored_bytes), "n");
      cell(tr, s.complete ? "complete" : s.job ? `${s.job.state} ${Math.round(100 * s.job.progress)} %` : "incomplete");
      return tr;
    }),
  );
}

async function upload(event) {
  event.preventDefault();
  const file = $("profile-file").files[0];
  const out = $("upload-result");
  if (!file) return;
  const form = new FormData();
  form.append("file", file, file.name);
  out.textContent = "Uploading…";
  out.className = "";
  try {
    // an ERD file has no positions: the server places its first sample at x0_m (default 0)
    const x0 = $("erd-x0").value;
    const query = x0 !== "" && /\.erd$/i.test(file.name) ? `?x0_m=${encodeURIComponent(x0)}` : "";
    const summary = await api("PUT", `/v1/bridges/${encodeURIComponent(state.bridge.id)}/profile${query}`, form);
    out.textContent = `Stored as version ${summary.version} (${summary.n_samples} samples).`;
    const versions = await api("GET", `/v1/bridges/${encodeURIComponent(state.bridge.id)}/profiles`);
    renderVersions(versions.items);
    await drawProfile(versions.items[0]);
  } catch (e) {
    out.textContent = e.message;
    out.className = "error";
  }
}

// ---- precompute --------------------------------------------------------------------------------

function stopPolling() {
  if (state.polling) clearTimeout(state.polling);
  state.polling = null;
}

function setBar(fraction) {
  const pct = Math.round(100 * fraction);
  const bar = $("job-bar");
  bar.setAttribute("aria-valuenow", String(pct));
  bar.setAttribute("aria-valuetext", `${pct} %`);
  bar.firstElementChild.style.width = `${pct}%`;
}

async function precompute(event) {
  event.preventDefault();
  stopPolling();
  const body = {
    vehicle_id: $("vehicle").value,
    speed_kmh: { min: Number($("pc-speed-min").value), max: Number($("pc-speed-max").value) },
    damping_kns_m: { min: Number($("pc-damping-min").value), max: Number($("pc-damping-max").value) },
    approach_m: Number($("pc-approach").value),
  };
  if ($("pc-n-speeds").value) body.n_speeds = Number($("pc-n-speeds").value);
  $("job").hidden = false;
  setBar(0);
  $("job-state").textContent = "Queueing…";
  $("job-state").className = "";
  try {
    const job = await api("POST", `/v1/bridges/${encodeURIComponent(state.bridge.id)}/precompute`, body);
    follow(job.job_id, state.bridge.id);
  } catch (e) {
    $("job-state").textContent = e.message;
    $("job-state").className = "error";
  }
}

async function follow(jobId, bridgeId) {
  let job;
  try {
    job = await api("GET", `/v1/jobs/${encodeURIComponent(jobId)}`);
  } catch (e) {
    $("job-state").textContent = e.message;
    $("job-state").className = "error";
    return;
  }
  if (!state.bridge || state.bridge.id !== bridgeId) return; // the person moved on
  setBar(job.state === "done" ? 1 : job.progress);
  const text = { queued: "Queued", running: "Running", done: "Done", failed: "Failed", cancelled: "Cancelled" }[job.state] || job.state;
  $("job-state").textContent = `${text}: ${Math.round(100 * job.progress)} % (job ${job.job_id})${job.error ? " — " + job.error : ""}`;
  $("job-state").className = job.state === "failed" ? "error" : "";
  if (job.state === "done" || job.state === "failed" || job.state === "cancelled") {
    await showSets();
    return;
  }
  state.polling = setTimeout(() => follow(jobId, bridgeId), 500);
}

// ---- the answer --------------------------------------------------------------------------------

function computeBody() {
  const body = { vehicle_id: $("vehicle").value, speed_kmh: Number($("speed").value) };
  const u = Number($("speed-uncertainty").value || 0);
  if (u > 0) body.speed_uncertainty_kmh = u;
  return body;
}

async function answer(event) {
  event.preventDefault();
  state.verify = null;
  try {
    state.answer = await api("POST", `/v1/bridges/${encodeURIComponent(state.bridge.id)}/optimal-damping`, computeBody());
    flash("");
  } catch (e) {
    state.answer = null;
    flash(e.message);
  }
  drawAnswer();
}

async function verify() {
  const body = computeBody();
  delete body.speed_uncertainty_kmh; // verify simulates one speed
  const button = $("verify");
  button.disabled = true;
  button.textContent = "Verifying…";
  try {
    state.verify = await api("POST", `/v1/bridges/${encodeURIComponent(state.bridge.id)}/verify`, body);
    flash("");
  } catch (e) {
    flash(e.message);
  } finally {
    button.disabled = false;
    button.textContent = "Verify";
  }
  drawAnswer();
}

function drawAnswer() {
  const box = $("dae-plot");
  const a = state.answer, v = state.verify;
  const rows = [];
  const row = (k, val) => {
    const tr = document.createElement("tr");
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = k;
    tr.append(th);
    cell(tr, val, "n");
    rows.push(tr);
  };
  if (a) {
    row("Optimal damping (kN·s/m)", num(a.damping_kns_m, 2));
    row("DAE at the optimum", num(a.dae, 4));
    row("Passive damping (kN·s/m)", num(a.passive_damping_kns_m, 2));
    row("DAE at the passive damping", num(a.dae_passive, 4));
    row("Speed (km/h)", a.speed_band_kmh ? `${a.speed_kmh} (worst over ${a.speed_band_kmh[0]}–${a.speed_band_kmh[1]})` : a.speed_kmh);
    if (a.at_bound) row("Note", `the optimum is at the ${a.at_bound} end of the precomputed damping range`);
  }
  if (v) {
    row("Best full-simulation damping (kN·s/m)", num(v.optimum.damping_kns_m, 2));
    row("Best full-simulation DAF", num(v.optimum.daf, 4));
  }
  $("answer-rows").replaceChildren(...rows);
  $("verify-table").hidden = !v;
  $("verify-rows").replaceChildren(
    ...(v ? v.results : []).map((r) => {
      const tr = document.createElement("tr");
      cell(tr, num(r.damping_kns_m, 2), "n");
      cell(tr, num(r.daf, 4), "n");
      cell(tr, num(r.dae, 4), "n");
      return tr;
    }),
  );
  if (!a && !v) {
    box.setAttribute("aria-label", "DAE against damping: nothing asked yet");
    box.replaceChildren(document.createTextNode("Pick a speed and ask for the optimal damping."));
    return;
  }
  const series = [], marks = [];
  if (a) {
    series.push({ x: a.curve.damping_kns_m, y: a.curve.dae, kind: "line", cls: "dae", label: "DAE (prediction)" });
    marks.push({ x: a.damping_kns_m, y: a.dae, cls: "optimum", label: `optimum ${num(a.damping_kns_m, 1)}`, legend: "optimum" });
    marks.push({ x: a.passive_damping_kns_m, y: a.dae_passive, cls: "passive", label: `passive ${num(a.passive_damping_kns_m, 1)}`, legend: "passive damping", row: 1 });
  }
  if (v) {
    series.push({ x: v.results.map((r) => r.damping_kns_m), y: v.results.map((r) => r.daf), kind: "points", cls: "daf", label: "DAF (full simulation)" });
    series.push({ x: [v.optimum.damping_kns_m], y: [v.optimum.daf], kind: "points", cls: "best", label: `best DAF, refined (${num(v.optimum.damping_kns_m, 2)})` });
  }
  box.setAttribute(
    "aria-label",
    "DAE against damping" +
      (a ? `: optimum ${num(a.damping_kns_m, 2)} kN·s/m with DAE ${num(a.dae, 4)}; passive ${num(a.passive_damping_kns_m, 2)} kN·s/m with DAE ${num(a.dae_passive, 4)}` : "") +
      (v ? `; ${v.results.length} full-simulation DAF points` : ""),
  );
  bfdPlot.plot(box, { xLabel: "drive-axle damping (kN·s/m)", yLabel: "DAE / DAF", series, marks });
}

// ---- keys --------------------------------------------------------------------------------------

async function showKeys() {
  show("keys");
  if (!state.me || state.me.role !== "admin") {
    $("key-rows").replaceChildren();
    flash("Keys are managed with an admin key; this key is a client key.");
    return;
  }
  const page = await api("GET", "/v1/api-keys?limit=500");
  $("keys-more").textContent = page.total > page.items.length ? `The first ${page.items.length} of ${page.total} keys.` : "";
  $("key-rows").replaceChildren(
    ...page.items.map((k) => {
      const tr = document.createElement("tr");
      cell(tr, k.name);
      cell(tr, k.role);
      cell(tr, k.prefix);
      cell(tr, when(k.created_at));
      cell(tr, when(k.last_used_at));
      cell(tr, when(k.expires_at));
      cell(tr, when(k.revoked_at));
      const td = cell(tr, "");
      if (!k.revoked_at) {
        const button = document.createElement("button");
        button.type = "button";
        button.textContent = "Revoke";
        button.setAttribute("aria-label", `Revoke ${k.name} (${k.prefix})`);
        button.addEventListener("click", () => revoke(k));
        td.replaceChildren(button);
      }
      return tr;
    }),
  );
}

function forgetNewKey() {
  $("new-key-value").textContent = "";
  $("copy-result").textContent = "";
  $("new-key").hidden = true;
}

async function createKey(event) {
  event.preventDefault();
  const body = { name: $("key-name").value, role: $("key-role").value };
  if ($("key-ttl").value) body.ttl_s = Number($("key-ttl").value) * 86400;
  try {
    const created = await api("POST", "/v1/api-keys", body);
    $("new-key-value").textContent = created.key;
    $("copy-result").textContent = "";
    $("new-key").hidden = false;
    flash("");
    await showKeys();
  } catch (e) {
    flash(e.message);
  }
}

async function revoke(k) {
  if (!confirm(`Revoke the key ${k.name} (${k.prefix})? Clients using it are refused at once.`)) return;
  try {
    await api("DELETE", `/v1/api-keys/${encodeURIComponent(k.id)}`);
    await showKeys();
  } catch (e) {
    flash(e.message);
  }
}

async function copyKey() {
  const text = $("new-key-value").textContent;
  try {
    await navigator.clipboard.writeText(text);
    $("copy-result").textContent = "Copied.";
  } catch (_) {
    // no clipboard (a page not on https or localhost): select it for the person to copy
    const range = document.createRange();
    range.selectNodeContents($("new-key-value"));
    getSelection().removeAllRanges();
    getSelection().addRange(range);
    $("copy-result").textContent = "Selected: press Ctrl+C to copy.";
  }
}

// ---- routing -----------------------------------------------------------------------------------

async function route() {
  stopPolling();
  flash("");
  forgetNewKey(); // shown once: leaving the keys view forgets it
  if (!sessionStorage.getItem(KEY_SLOT)) return show("signin");
  try {
    if (!state.me) state.me = await api("GET", "/v1/me");
    const hash = location.hash.replace(/^#\/?/, "");
    const [view, id] = hash.split("/");
    if (view === "bridges" && id) await showBridge(decodeURIComponent(id));
    else if (view === "keys") await showKeys();
    else await showBridges();
  } catch (e) {
    flash(e.message);
  }
}

document.addEventListener("DOMContentLoaded", () => {
  $("signin-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    const input = $("api-key");
    try {
      await signIn(input.value.trim());
      input.value = "";
      if (!location.hash || location.hash === "#") location.hash = "#/bridges";
      else await route();
    } catch (e) {
      flash(e.message);
    }
  });
  $("sign-out").addEventListener("click", () => signOut(""));
  $("bridge-search").addEventListener("submit", (event) => {
    event.preventDefault();
    state.name = $("bridge-name").value.trim();
    state.page = 0;
    showBridges().catch((e) => flash(e.message));
  });
  $("prev-page").addEventListener("click", () => { state.page--; showBridges().catch((e) => flash(e.message)); });
  $("next-page").addEventListener("click", () => { state.page++; showBridges().catch((e) => flash(e.message)); });
  $("upload-form").addEventListener("submit", upload);
  $("precompute-form").addEventListener("submit", precompute);
  $("answer-form").addEventListener("submit", answer);
  $("verify").addEventListener("click", verify);
  $("key-form").addEventListener("submit", createKey);
  $("copy-key").addEventListener("click", copyKey);
  window.addEventListener("hashchange", route);
  const said = sessionStorage.getItem(FLASH_SLOT);
  sessionStorage.removeItem(FLASH_SLOT);
  route().then(() => { if (said) flash(said); });
});
