// ple_jax labelling app, shared by the participant page (app.js) and the experimenter page (experimenter.js):
// the sign-in token and the one JSON request helper. Loaded before either page's own script.
"use strict";

const $ = (id) => document.getElementById(id);

// A personal link is http://host:port/#token=…: a fragment never reaches the server in a URL (nor a Referer);
// it is kept for this tab only (sessionStorage) and sent as a Bearer token. label/access.py.
function readToken() {
  const m = location.hash.match(/token=([A-Za-z0-9_-]+)/);
  if (m) {
    sessionStorage.setItem("pleToken", m[1]);
    history.replaceState(null, "", location.pathname + location.search); // out of the address bar and history
  }
  return sessionStorage.getItem("pleToken");
}
const token = readToken();

// One request with the token (and a JSON body when given); a non-2xx answer throws an Error carrying the
// server's `error` text and the HTTP status. Returns the Response.
async function call(method, path, body) {
  const opt = { method, headers: {} };
  if (token) opt.headers["Authorization"] = `Bearer ${token}`;
  if (body !== undefined) {
    opt.headers["Content-Type"] = "application/json";
    opt.body = JSON.stringify(body);
  }
  const r = await fetch(path, opt);
  if (!r.ok) {
    let msg = `HTTP ${r.status}`;
    try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
    const err = new Error(msg);
    err.status = r.status;
    throw err;
  }
  return r;
}

function setStatus(id, text, error) {
  const el = $(id);
  el.textContent = text;
  el.classList.toggle("error", !!error);
}
