// ple_jax labelling page: plain JS + canvas. Trajectories arrive as capsule segments [T, G, 4] in metres
// (label/render.py); this file only draws them and talks to the JSON API (label/server.py).
"use strict";

const state = {
  user: null, pair: null, busy: false, anims: [], speed: 0.5, generated: 0, surveyItem: null,
  paused: false, scrub: 0, adaptedLabels: 0, labelled: 0, total: 0, info: null,
};
window.pleState = state; // read by the browser test

// The token, `call`, `setStatus` and `$`: common.js. api: the answer's JSON document.
async function api(method, path, body) {
  const r = await call(method, path, body);
  try { return await r.json(); } catch (e) { return { error: `HTTP ${r.status}` }; }
}

// ----- drawing -----

class Animation {
  constructor(canvas, traj, bounds) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.traj = traj;
    this.T = traj.segments.length;
    this.frame = 0;
    this.start = performance.now();
    this.bounds = bounds || topBounds([traj]);
    canvas.dataset.frames = String(this.T);
  }
  period() { return (this.traj.dt * 1000) / state.speed; }
  tick(now) {
    if (this.group === "pair" && state.paused) { // paused: the scrub bar says which frame
      this.frame = Math.min(state.scrub, this.T - 1);
    } else {
      const f = Math.floor(Math.max(0, now - this.start) / this.period()) % (this.T + 4); // short pause at the end
      this.frame = Math.min(f, this.T - 1);
      if (this.group === "pair") { state.scrub = this.frame; $("scrub").value = String(this.frame); }
    }
    this.draw(this.frame);
  }
  draw(i) {
    const { ctx, canvas, traj } = this;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    if (traj.view === "side") this.drawSide(i); else this.drawTop(i);
    ctx.fillStyle = "#888";
    ctx.font = "11px sans-serif";
    ctx.fillText(`t = ${(i * traj.dt).toFixed(2)} s`, 6, 14);
    canvas.dataset.frame = String(i);
  }
  drawSide(i) {
    const { ctx, canvas, traj } = this;
    const s = canvas.height / 2.3; // px per metre, z in [-0.15, 2.15]
    const cx = traj.follow ? traj.follow[i] : 0;
    const X = (x) => canvas.width / 2 + (x - cx) * s;
    const Z = (z) => canvas.height - (z + 0.15) * s;
    ctx.strokeStyle = "#999"; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(0, Z(0)); ctx.lineTo(canvas.width, Z(0)); ctx.stroke();
    const half = canvas.width / 2 / s;
    for (let x = Math.ceil((cx - half) / 0.5) * 0.5; x < cx + half; x += 0.5) { // ticks move with the world
      ctx.beginPath(); ctx.moveTo(X(x), Z(0)); ctx.lineTo(X(x), Z(0) + 6); ctx.stroke();
    }
    traj.segments[i].forEach((seg, g) => {
      const geom = traj.geoms[g];
      ctx.strokeStyle = geom.color; ctx.lineCap = "round";
      ctx.lineWidth = Math.max(2, 2 * geom.radius * s);
      ctx.beginPath(); ctx.moveTo(X(seg[0]), Z(seg[1])); ctx.lineTo(X(seg[2]), Z(seg[3])); ctx.stroke();
    });
  }
  drawTop(i) {
    const { ctx, canvas, traj, bounds } = this;
    const [x0, y0, x1, y1] = bounds;
    const s = Math.min((canvas.width - 30) / (x1 - x0), (canvas.height - 30) / (y1 - y0));
    const X = (x) => 15 + (x - x0) * s + ((canvas.width - 30) - (x1 - x0) * s) / 2;
    const Y = (y) => canvas.height - 15 - (y - y0) * s - ((canvas.height - 30) - (y1 - y0) * s) / 2;
    ctx.strokeStyle = "#ddd"; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(X(0), 0); ctx.lineTo(X(0), canvas.height); ctx.moveTo(0, Y(0)); ctx.lineTo(canvas.width, Y(0)); ctx.stroke();
    const path = traj.segments.map((f) => f[0]);
    ctx.strokeStyle = "#cfe9dc"; ctx.lineWidth = 2;
    ctx.beginPath(); path.forEach((p, t) => (t ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1])))); ctx.stroke();
    ctx.strokeStyle = "#22aa77"; ctx.lineWidth = 3;
    ctx.beginPath(); path.slice(0, i + 1).forEach((p, t) => (t ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1])))); ctx.stroke();
    const p = path[i];
    ctx.fillStyle = traj.geoms[0].color;
    ctx.beginPath(); ctx.arc(X(p[0]), Y(p[1]), 7, 0, 2 * Math.PI); ctx.fill();
  }
}

function topBounds(trajs) {
  let b = [Infinity, Infinity, -Infinity, -Infinity];
  for (const t of trajs) for (const f of t.segments) for (const s of f) {
    b = [Math.min(b[0], s[0], s[2]), Math.min(b[1], s[1], s[3]), Math.max(b[2], s[0], s[2]), Math.max(b[3], s[1], s[3])];
  }
  const pad = 0.1 + 0.05 * Math.max(b[2] - b[0], b[3] - b[1]);
  return [b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad];
}

function animate(group, pairs) {
  // pairs: [[canvas, traj], ...]; top views in a group share one scale so sizes compare fairly
  const shared = topBounds(pairs.map((p) => p[1]));
  state.anims = state.anims.filter((a) => a.group !== group);
  for (const [canvas, traj] of pairs) {
    const a = new Animation(canvas, traj, shared);
    a.group = group;
    state.anims.push(a);
  }
}

function setPaused(paused) {
  state.paused = paused;
  $("play").textContent = paused ? "▶ play" : "❚❚ pause";
  if (!paused) { // play on from the frame on screen
    const now = performance.now();
    for (const a of state.anims) if (a.group === "pair") a.start = now - state.scrub * a.period();
  }
}

function scrubTo(frame) {
  state.scrub = frame;
  setPaused(true);
}

function loop(now) {
  requestAnimationFrame(loop); // first: one bad frame must not stop every animation
  for (const a of state.anims) a.tick(now);
}

// ----- labelling -----

const userPath = (rest) => `/api/users/${encodeURIComponent(state.user)}${rest}`;

function showProgress(doc) {
  $("progress").textContent = `${doc.labelled} / ${doc.total}`;
  state.labelled = doc.labelled;
  state.total = doc.total;
  $("undo").disabled = doc.labelled <= state.adaptedLabels; // labels an adaptation used are final
}

async function loadNext() {
  const doc = await api("GET", userPath("/next"));
  showProgress(doc);
  const finished = doc.done;
  $("pair").hidden = finished;
  $("playback").hidden = finished;
  $("done").hidden = !finished;
  for (const id of ["choose-left", "choose-tie", "choose-right"]) $(id).disabled = finished;
  state.pair = finished ? null : doc;
  if (!finished) {
    $("scrub").max = String(doc.left.segments.length - 1);
    state.scrub = 0;
    animate("pair", [[$("left"), doc.left], [$("right"), doc.right]]);
    setPaused(state.paused); // a paused page stays paused, at the new pair's first frame
  } else state.anims = state.anims.filter((a) => a.group !== "pair");
}

async function choose(choice) {
  if (!state.pair || state.busy) return;
  state.busy = true;
  try {
    const doc = await api("POST", userPath("/labels"), { pair_id: state.pair.pair_id, choice });
    showProgress(doc);
    setStatus("label-status", `saved: ${choice}`);
    await loadNext();
  } catch (e) {
    if (e.status === 409) { // labelled meanwhile (another tab or window): go on with the next pair
      setStatus("label-status", "that pair was already labelled (in another tab?): here is the next one");
      try { await loadNext(); } catch (e2) { setStatus("label-status", e2.message, true); }
    } else setStatus("label-status", e.message, true);
  } finally {
    state.busy = false;
  }
}

async function undo() {
  if (state.busy) return;
  state.busy = true;
  try {
    await api("POST", userPath("/undo"), {});
    setStatus("label-status", "label taken back: choose again");
    await loadNext();
  } catch (e) {
    setStatus("label-status", e.message, true);
  } finally {
    state.busy = false;
  }
}

async function enter(doc) {
  // doc: the person's document (/api/me, or the answer to signing in with --auth none)
  state.user = doc.user;
  state.adaptedLabels = doc.adapted_labels || 0;
  $("who").textContent = doc.user;
  $("criterion").value = doc.criterion || "";
  $("signin").hidden = true;
  if (state.info.instructions && !doc.instructions_read) {
    const ins = await api("GET", "/api/instructions");
    const box = $("instructions-text");
    box.innerHTML = "";
    for (const para of ins.text.split(/\n\s*\n/)) { // plain text: paragraphs, never HTML
      const p = document.createElement("p");
      p.textContent = para;
      box.appendChild(p);
    }
    $("instructions").hidden = false;
    return;
  }
  $("instructions").hidden = true;
  $("app").hidden = false;
  await loadNext();
}

async function instructionsDone() {
  try {
    await api("POST", userPath("/instructions"), {});
    $("instructions").hidden = true;
    $("app").hidden = false;
    await loadNext();
  } catch (e) {
    setStatus("instructions-status", e.message, true);
  }
}

async function start() { // --auth none only: sign in with a name
  const name = $("name").value.trim();
  try {
    await enter(await api("POST", "/api/users", { name }));
  } catch (e) {
    setStatus("signin-status", e.message, true);
  }
}

async function saveCriterion() {
  try {
    const doc = await api("POST", userPath("/criterion"), { text: $("criterion").value });
    setStatus("criterion-status", `saved (${doc.criterion.length} characters)`);
  } catch (e) {
    setStatus("criterion-status", e.message, true);
  }
}

async function adapt() {
  $("adapt").disabled = true;
  setStatus("adapt-status", "adapting…");
  try {
    const doc = await api("POST", userPath("/adapt"), {});
    state.adaptedLabels = doc.n_labels;
    $("undo").disabled = state.labelled <= state.adaptedLabels;
    setStatus("adapt-status", `adapted on ${doc.n_labels} labels in ${doc.seconds.toFixed(1)} s (loss ${doc.final_loss.toFixed(3)}): motions generated for you`);
    const box = $("generated");
    box.innerHTML = "";
    const pairs = doc.trajectories.map((t) => {
      const c = document.createElement("canvas");
      c.width = 360; c.height = 260; c.className = "generated";
      box.appendChild(c);
      return [c, t];
    });
    animate("generated", pairs);
    state.generated = pairs.length;
  } catch (e) {
    setStatus("adapt-status", e.message, true);
  } finally {
    $("adapt").disabled = false;
  }
}

async function survey() {
  setStatus("survey-status", "generating…");
  try {
    const doc = await api("POST", userPath("/survey"), {});
    state.surveyItem = doc.item_id;
    const box = $("survey-options");
    box.innerHTML = "";
    const pairs = doc.options.map((t, k) => {
      const fig = document.createElement("figure");
      const c = document.createElement("canvas");
      c.width = 300; c.height = 220;
      const b = document.createElement("button");
      b.textContent = `${String.fromCharCode(65 + k)} is closest`;
      b.className = "vote";
      b.onclick = () => vote(k);
      fig.appendChild(c); fig.appendChild(document.createElement("br")); fig.appendChild(b);
      box.appendChild(fig);
      return [c, t];
    });
    animate("survey", pairs);
    setStatus("survey-status", `item ${doc.item_id}: which is closest to your criterion?`);
  } catch (e) {
    setStatus("survey-status", e.message, true);
  }
}

async function vote(option) {
  try {
    await api("POST", userPath(`/survey/${state.surveyItem}`), { option });
    setStatus("survey-status", `vote recorded (option ${String.fromCharCode(65 + option)})`);
    $("survey-options").querySelectorAll("button.vote").forEach((b) => (b.disabled = true));
  } catch (e) {
    setStatus("survey-status", e.message, true);
  }
}

document.addEventListener("keydown", (ev) => {
  if (!state.user || $("app").hidden || ["TEXTAREA", "INPUT", "SELECT"].includes(document.activeElement.tagName)) return;
  const choice = { ArrowLeft: "left", ArrowRight: "right", ArrowDown: "tie" }[ev.key];
  if (choice) { ev.preventDefault(); choose(choice); }
  if (ev.key === "p") { ev.preventDefault(); setPaused(!state.paused); }
});

window.addEventListener("load", async () => {
  $("start").onclick = start;
  $("name").addEventListener("keydown", (ev) => { if (ev.key === "Enter") start(); });
  $("choose-left").onclick = () => choose("left");
  $("choose-right").onclick = () => choose("right");
  $("choose-tie").onclick = () => choose("tie");
  $("undo").onclick = undo;
  $("play").onclick = () => setPaused(!state.paused);
  $("scrub").addEventListener("input", (ev) => scrubTo(parseInt(ev.target.value, 10)));
  $("instructions-done").onclick = instructionsDone;
  $("save-criterion").onclick = saveCriterion;
  $("adapt").onclick = adapt;
  $("survey").onclick = survey;
  $("speed").onchange = (ev) => { state.speed = parseFloat(ev.target.value); setPaused(state.paused); };
  requestAnimationFrame(loop);
  try {
    const info = state.info = await api("GET", "/api/info");
    $("info").textContent = `${info.task} · ${info.episodes} episodes · segments of ${info.segment_length} steps · ${info.pairs} pairs per person`;
    $("criterion").maxLength = info.max_text;
    if (info.auth === "none") { $("signin").hidden = false; return; }
    if (!token) { $("nolink").hidden = false; return; }
    const me = await api("GET", "/api/me");
    if (me.role === "experimenter") { location.replace("/experimenter"); return; }
    await enter(me);
  } catch (e) {
    $("info").textContent = e.message;
    if (e.status === 401) $("nolink").hidden = false;
  }
});
