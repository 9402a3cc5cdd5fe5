// ple_jax experimenter page: participants and their links, survey results, exports. Every request carries
// the experimenter token (from the link's #token=…, kept for this tab only), as the participant page does
// (common.js: the token, `call`, `setStatus`).
"use strict";

const api = async (method, path, body) => (await call(method, path, body)).json();

function cell(row, text) {
  const td = document.createElement("td");
  td.textContent = String(text);
  row.appendChild(td);
  return td;
}

async function showParticipants() {
  const { users } = await api("GET", "/api/users");
  const body = $("participants").querySelector("tbody");
  body.innerHTML = "";
  for (const u of users) {
    const tr = document.createElement("tr");
    cell(tr, u.name);
    cell(tr, `${u.labelled} / ${u.total}`);
    cell(tr, u.adaptations);
    cell(tr, u.votes);
    cell(tr, u.link ? "yes" : "no");
    const b = document.createElement("button");
    b.textContent = "adapt for them";
    b.disabled = u.labelled === 0;
    b.onclick = () => adaptFor(u.name, b);
    cell(tr, "").appendChild(b);
    body.appendChild(tr);
  }
}

async function adaptFor(name, button) {
  button.disabled = true;
  try {
    const doc = await api("POST", `/api/users/${encodeURIComponent(name)}/adapt`, {});
    setStatus("create-status", `${name}: adapted on ${doc.n_labels} labels in ${doc.seconds.toFixed(1)} s`);
    await showParticipants();
  } catch (e) {
    setStatus("create-status", `${name}: ${e.message}`, true);
    button.disabled = false;
  }
}

async function create() {
  const name = $("new-name").value.trim();
  try {
    const doc = await api("POST", "/api/users", { name, reissue: $("reissue").checked });
    $("new-link").textContent = doc.link ? `${doc.user}: ${doc.link}` : `${doc.user} (no tokens: --auth none)`;
    setStatus("create-status", doc.created ? "created; hand this link to them only" : "new link; the old one no longer works");
    await showParticipants();
  } catch (e) {
    setStatus("create-status", e.message, true);
  }
}

async function showResults() {
  const r = await api("GET", "/api/survey/results");
  const head = $("results-head");
  head.querySelectorAll("th.method").forEach((th) => th.remove());
  for (const m of r.methods) {
    const th = document.createElement("th");
    th.className = "method";
    th.textContent = m;
    head.appendChild(th);
  }
  const body = $("results").querySelector("tbody");
  body.innerHTML = "";
  for (const [name, u] of Object.entries(r.users)) {
    const tr = document.createElement("tr");
    cell(tr, name);
    cell(tr, u.items);
    for (const m of r.methods) cell(tr, u.votes[m]);
    body.appendChild(tr);
  }
  const total = $("results-total");
  total.innerHTML = "";
  cell(total, "all");
  cell(total, "");
  for (const m of r.methods) cell(total, r.total[m]);
  const png = await (await call("GET", "/api/survey/plot.png")).blob();
  $("plot").src = URL.createObjectURL(png);
}

async function download(path, filename) {
  try {
    const blob = await (await call("GET", path)).blob();
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = filename;
    document.body.appendChild(a);
    a.click();
    a.remove();
    setStatus("export-status", `${filename} downloaded`);
  } catch (e) {
    setStatus("export-status", e.message, true);
  }
}

window.addEventListener("load", async () => {
  $("create").onclick = create;
  $("new-name").addEventListener("keydown", (ev) => { if (ev.key === "Enter") create(); });
  $("export-labels").onclick = () => download("/api/export", "labels.json");
  $("export-study").onclick = () => download("/api/export/study", "study.json");
  try {
    const info = await api("GET", "/api/info");
    $("info").textContent = `${info.task} · ${info.dataset} · segments of ${info.segment_length} steps · ${info.pairs} pairs per person`;
    if (info.auth === "tokens") {
      if (!token) { $("nolink").hidden = false; return; }
      const me = await api("GET", "/api/me");
      if (me.role !== "experimenter") { $("nolink").hidden = false; $("info").textContent = "this is a participant's link"; return; }
    }
    $("exp").hidden = false;
    await showParticipants();
    await showResults();
  } catch (e) {
    $("info").textContent = e.message;
    if (e.status === 401 || e.status === 403) $("nolink").hidden = false;
  }
});
