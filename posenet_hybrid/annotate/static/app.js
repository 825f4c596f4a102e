// Posebit annotation page (thesis §6.6). Plain JavaScript, no build step.
// All text from the server is inserted with textContent, never as HTML.
"use strict";

const NAME_KEY = "posebit-annotator";
const PENDING_KEY = "posebit-pending";
const MAX_SECONDS = 600; // time of one question is capped (breaks do not count)

const S = {
  config: null, annotator: null, index: 0, image: null, answers: {}, page: 0, cur: 0,
  progress: null, mark: 0, pending: [], sending: false, errors: 0, warned: null,
};

const $ = (id) => document.getElementById(id);

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

async function api(path, body) {
  const opts = body === undefined ? {} : {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
  };
  const r = await fetch(path, opts); // throws when the server is unreachable
  let data = {};
  try { data = await r.json(); } catch (e) { data = { error: r.statusText }; }
  return { ok: r.ok, status: r.status, data };
}

const plural = (n, one, many) => `${n} ${n === 1 ? one : (many || one + "s")}`;

function notice(text, cls) {
  const p = el("p", { class: "notice " + (cls || "") }, text);
  $("notices").appendChild(p);
  return p;
}

// ------------------------------------------------------------------ start
async function init() {
  try { S.pending = JSON.parse(localStorage.getItem(PENDING_KEY) || "[]"); } catch (e) { S.pending = []; }
  const r = await api("/api/config");
  S.config = r.data;
  for (const m of S.config.messages) notice(m, "warn");
  if (S.config.bad_images.length) {
    const d = el("details", { class: "notice warn", id: "bad-images" });
    d.appendChild(el("summary", {}, `${S.config.bad_images.length} unreadable image(s) skipped`));
    const ul = el("ul");
    for (const b of S.config.bad_images) ul.appendChild(el("li", {}, `${b.image}: ${b.reason}`));
    d.appendChild(ul);
    $("notices").appendChild(d);
  }
  S.bits = Object.fromEntries(S.config.posebits.map((b) => [b.name, b]));
  $("login-form").addEventListener("submit", (ev) => { ev.preventDefault(); login($("name").value); });
  $("switch").addEventListener("click", () => { localStorage.removeItem(NAME_KEY); showLogin(); });
  $("next").addEventListener("click", next);
  $("back").addEventListener("click", back);
  $("review").addEventListener("click", () => loadImage(S.config.n_images - 1, true));
  $("first-gap").addEventListener("click", (ev) => { ev.preventDefault(); loadImage(S.progress.resume); });
  $("image").addEventListener("click", () => zoom(true));
  $("zoom").addEventListener("click", () => zoom(false));
  document.addEventListener("keydown", onKey);
  // answers not yet stored on the server (offline) would be lost with the tab: ask first
  window.addEventListener("beforeunload", (ev) => {
    if (S.pending.length) { ev.preventDefault(); ev.returnValue = ""; }
  });
  const name = localStorage.getItem(NAME_KEY);
  if (name) await login(name); else showLogin();
  flush();
}

function showLogin() {
  $("work").hidden = true; $("done").hidden = true; $("login").hidden = false;
  $("switch").hidden = true; $("who").textContent = "";
  $("name").focus();
}

async function login(name) {
  const r = await api("/api/login", { annotator: name });
  if (!r.ok) { $("login-error").textContent = r.data.error; showLogin(); return; }
  S.annotator = r.data.annotator;
  localStorage.setItem(NAME_KEY, S.annotator);
  $("login").hidden = true; $("switch").hidden = false;
  $("who").textContent = "Annotator: " + S.annotator;
  S.progress = r.data.progress;
  await loadImage(r.data.resume);
}

// ------------------------------------------------------------------ images and pages
async function loadImage(i, lastPage) {
  const r = await api(`/api/state?annotator=${encodeURIComponent(S.annotator)}&image=${i}`);
  if (!r.ok) { notice(r.data.error, "error"); return; }
  S.progress = r.data.progress;
  S.index = r.data.index;
  document.body.dataset.index = String(S.index);
  hideWarning();
  zoom(false);
  if (r.data.done) {
    $("work").hidden = true; $("done").hidden = false;
    document.body.dataset.page = "";
    renderDone();
    return;
  }
  $("done").hidden = true; $("work").hidden = false;
  S.image = r.data.image;
  S.answers = r.data.answers;
  for (const it of S.pending) if (it.image === S.image && it.annotator === S.annotator) S.answers[it.posebit] = it.answer;
  const img = $("image");
  img.onerror = () => { $("image-name").textContent = S.image + " (could not be shown)"; };
  img.src = r.data.url;
  $("zoom-image").src = r.data.url;
  $("image-name").textContent = S.image;
  setPage(lastPage ? S.config.pages.length - 1 : r.data.page);
}

function setPage(k) {
  hideWarning();
  S.page = k;
  const names = S.config.pages[k];
  const first = names.findIndex((n) => !(n in S.answers));
  S.cur = first < 0 ? 0 : first;
  S.mark = performance.now();
  render();
}

// Unanswered questions (no yes/no/skip) of page k, or of the whole image (k undefined).
function gaps(k) {
  const names = k === undefined ? S.config.pages.flat() : S.config.pages[k];
  return names.filter((n) => !(n in S.answers));
}

// Leaving a page (or, from its last page, the image) with unanswered questions: the first
// time, select the first of them on this page and warn; the same move again leaves them.
function mayLeave(dir) {
  const toImage = dir === "back" ? S.page === 0 : S.page === S.config.pages.length - 1;
  const open = dir === "next" && toImage ? gaps() : gaps(S.page);
  const key = `${S.index}:${S.page}:${dir}`;
  if (!open.length || S.warned === key) return true;
  S.warned = key;
  const names = S.config.pages[S.page];
  const here = names.findIndex((n) => open.includes(n));
  if (here >= 0) { S.cur = here; render(); }
  const flat = S.config.pages.flat();
  const which = open.map((n) => flat.indexOf(n) + 1).join(", ");
  const what = dir === "next" && toImage ? "This image still has" : "This page still has";
  const where = dir === "next" ? (toImage ? "the next image" : "the next page")
    : (toImage ? "the previous image" : "the previous page");
  const w = $("gap-warning");
  w.textContent = `${what} ${plural(open.length, "unanswered question")} (${which}). ` +
    "Answer them (s skips one you cannot tell), or press " +
    `${dir === "next" ? "Enter / → / Next" : "← / b / Back"} again to go to ${where} anyway.`;
  w.hidden = false;
  document.body.dataset.warning = key;
  return false;
}

function hideWarning() {
  S.warned = null;
  $("gap-warning").hidden = true;
  delete document.body.dataset.warning;
}

function next() {
  if (!mayLeave("next")) return;
  if (S.page < S.config.pages.length - 1) setPage(S.page + 1);
  else loadImage(S.index + 1);
}

function back() {
  if (S.page === 0 && S.index === 0) return;
  if (!mayLeave("back")) return;
  if (S.page > 0) setPage(S.page - 1);
  else loadImage(S.index - 1, true);
}

function zoom(on) {
  $("zoom").hidden = !on;
  document.body.classList.toggle("zoomed", on);
}

// ------------------------------------------------------------------ answers
function answer(word, k) {
  const names = S.config.pages[S.page];
  if (k !== undefined) S.cur = k;
  const posebit = names[S.cur];
  const now = performance.now();
  const seconds = Math.min((now - S.mark) / 1000, MAX_SECONDS);
  S.mark = now;
  S.answers[posebit] = word;
  hideWarning();
  enqueue({ annotator: S.annotator, image: S.image, posebit, answer: word, seconds });
  // the next unanswered question after this one (wrapping), else the next one
  let nxt = -1;
  for (let d = 1; d <= names.length; d++) {
    const j = (S.cur + d) % names.length;
    if (!(names[j] in S.answers)) { nxt = j; break; }
  }
  S.cur = nxt >= 0 ? nxt : Math.min(S.cur + 1, names.length - 1);
  render();
}

function enqueue(item) {
  S.pending.push(item);
  localStorage.setItem(PENDING_KEY, JSON.stringify(S.pending));
  flush();
}

async function flush() {
  if (S.sending) return;
  S.sending = true;
  while (S.pending.length) {
    saveStatus();
    const it = S.pending[0];
    let r;
    try { r = await api("/api/answer", it); } catch (e) {
      saveStatus(true);
      S.sending = false;
      setTimeout(flush, 2000);
      return;
    }
    if (r.ok) {
      S.progress = r.data.progress;
      if (!$("done").hidden) renderDone();
    } else notice(`Answer not saved (${it.image}, ${it.posebit}): ${r.data.error}`, "error");
    S.pending.shift();
    localStorage.setItem(PENDING_KEY, JSON.stringify(S.pending));
  }
  S.sending = false;
  saveStatus();
  renderProgress();
  if (!$("done").hidden) renderDone();
}

function saveStatus(offline) {
  const s = $("save-status");
  const n = S.pending.length;
  s.dataset.pending = String(n);
  s.className = offline ? "error" : "";
  s.textContent = offline ? `Server unreachable: ${n} answer(s) waiting, retrying…`
    : n ? `Saving ${n} answer(s)…` : "All answers saved.";
}

// ------------------------------------------------------------------ drawing
function render() {
  const names = S.config.pages[S.page];
  const ol = $("questions");
  ol.replaceChildren();
  ol.start = S.page * S.config.pages[0].length + 1;
  names.forEach((name, k) => {
    const bit = S.bits[name];
    const a = S.answers[name];
    const li = el("li", { class: "question" + (k === S.cur ? " current" : "") + (a ? " answered-" + a : ""),
      "data-posebit": name });
    li.appendChild(el("span", { class: "qtext" }, bit.question));
    const row = el("span", { class: "buttons" });
    for (const [word, label] of [["yes", "Yes"], ["no", "No"], ["skip", "Skip"]]) {
      const b = el("button", { type: "button", class: word + (a === word ? " chosen" : ""), tabindex: "-1" }, label);
      b.addEventListener("click", (ev) => { ev.stopPropagation(); answer(word, k); });
      row.appendChild(b);
    }
    li.appendChild(row);
    li.addEventListener("click", () => { S.cur = k; render(); });
    ol.appendChild(li);
  });
  const bit = S.bits[names[S.cur]];
  $("helper-question").textContent = bit.question;
  for (const side of ["yes", "no"]) {
    const img = $("helper-" + side);
    img.hidden = !bit[side];
    if (bit[side]) img.src = bit[side];
    img.parentElement.classList.toggle("missing", !bit[side]);
    $(`helper-${side}-note`).textContent = bit[side + "_note"] ? ` (${bit[side + "_note"]})` : "";
  }
  document.body.dataset.page = String(S.page);
  document.body.dataset.current = names[S.cur];
  $("page-label").textContent = `page ${S.page + 1} of ${S.config.pages.length}`;
  renderProgress();
}

function renderProgress() {
  if (!S.progress || !S.config || S.image === null) return;
  const p = S.progress;
  const m = S.config.posebits.length;
  const here = S.config.posebits.filter((b) => b.name in S.answers).length;
  $("progress-text").textContent =
    `Image ${S.index + 1} of ${S.config.n_images} · ${here}/${m} answered here · ` +
    `you: ${p.images_done} of ${plural(p.images_total, "image")} complete, ` +
    `${p.answers} of ${plural(p.questions_total, "answer")}`;
  $("progress-bar").max = Math.max(p.questions_total, 1);
  $("progress-bar").value = p.answers;
}

// The end screen: what the server counts as still unanswered, and a link to the first gap.
function renderDone() {
  const p = S.progress;
  if (!p) return;
  const open = p.unanswered_questions;
  document.body.dataset.unanswered = String(open);
  $("done-gaps").hidden = open === 0;
  $("first-gap").hidden = open === 0;
  if (open === 0) {
    $("done-title").textContent = `All ${plural(p.images_total, "image")} are annotated — thank you!`;
    return;
  }
  $("done-title").textContent = "You reached the end, but some questions are unanswered";
  $("done-gaps").textContent = `${plural(open, "question")} on ${plural(p.unanswered_images, "image")} ` +
    `still ${open === 1 ? "has" : "have"} no answer (${p.images_done} of ` +
    `${plural(p.images_total, "image")} complete).`;
  const name = S.config.images[p.resume];
  $("first-gap").textContent = `Go to the first unanswered question (image ${p.resume + 1}: ${name})`;
  $("first-gap").href = `#image-${p.resume + 1}`;
}

// ------------------------------------------------------------------ keyboard
function onKey(ev) {
  const t = ev.target.tagName;
  if (ev.ctrlKey || ev.altKey || ev.metaKey || t === "INPUT" || t === "SELECT" || t === "TEXTAREA") return;
  if (t === "BUTTON" && (ev.key === "Enter" || ev.key === " ")) return; // the button's own click
  if (!$("zoom").hidden && (ev.key === "Escape" || ev.key === "z")) { ev.preventDefault(); zoom(false); return; }
  if ($("work").hidden) {
    if ((ev.key === "ArrowLeft" || ev.key === "b") && !$("done").hidden && S.config.n_images) {
      ev.preventDefault();
      loadImage(S.config.n_images - 1, true);
    }
    return;
  }
  const names = S.config.pages[S.page];
  const act = {
    y: () => answer("yes"), n: () => answer("no"), s: () => answer("skip"),
    ArrowDown: () => { S.cur = Math.min(S.cur + 1, names.length - 1); render(); },
    ArrowUp: () => { S.cur = Math.max(S.cur - 1, 0); render(); },
    ArrowRight: next, Enter: next, ArrowLeft: back, b: back, z: () => zoom(true),
  };
  act.j = act.ArrowDown; act.k = act.ArrowUp;
  const f = act[ev.key];
  if (f) { ev.preventDefault(); f(); }
}

init().catch((e) => notice("Could not start: " + e, "error"));
