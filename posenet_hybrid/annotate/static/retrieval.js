// Retrieval view (thesis Fig. 6.13, Fig. 6.15): images and MoCap poses sharing a posebyte.
// All text from the server is inserted with textContent, never as HTML.
// One search trigger: every change (image, posebits, ← / →) searches at once; the query
// (image and posebits) lives in the address, so a clicked match keeps the chosen posebits.
"use strict";

const $ = (id) => document.getElementById(id);
let CONFIG = null;
let QUESTION = {};
let SEQ = 0; // the latest search; answers of older ones are dropped

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

const plural = (n, one, many) => `${n} ${n === 1 ? one : (many || one + "s")}`;
const word = (v) => (v === null || v === undefined ? "unknown" : v ? "yes" : "no");

function chosenBits() {
  return [...document.querySelectorAll("#bits input:checked")].map((c) => c.value);
}

function queryUrl(image, bits) {
  return `/retrieval?image=${image}&bits=${encodeURIComponent(bits.join(","))}`;
}

async function init() {
  CONFIG = await (await fetch("/api/config")).json();
  QUESTION = Object.fromEntries(CONFIG.posebits.map((b) => [b.name, b.question]));
  const sel = $("image-select");
  CONFIG.images.forEach((name, i) => sel.appendChild(el("option", { value: String(i) }, `${i + 1}. ${name}`)));
  const params = new URLSearchParams(location.search);
  const first = new Set(params.has("bits") ? params.get("bits").split(",") : CONFIG.pages[0]);
  for (const b of CONFIG.posebits) {
    const lab = el("label", { class: "bit" });
    const box = el("input", { type: "checkbox", value: b.name });
    box.checked = first.has(b.name);
    box.addEventListener("change", search);
    lab.appendChild(box);
    lab.appendChild(document.createTextNode(" " + b.question + " "));
    lab.appendChild(el("code", {}, b.name));
    $("bits").appendChild(lab);
  }
  if (params.has("image") && Number(params.get("image")) < CONFIG.images.length) sel.value = params.get("image");
  $("query").addEventListener("submit", (ev) => { ev.preventDefault(); search(); });
  sel.addEventListener("change", search);
  $("prev-image").addEventListener("click", () => step(-1));
  $("next-image").addEventListener("click", () => step(1));
  $("all-bits").addEventListener("click", () => setAll(true));
  $("no-bits").addEventListener("click", () => setAll(false));
  if (CONFIG.images.length) search();
  else $("error").textContent = "No images.";
}

function setAll(on) {
  for (const box of document.querySelectorAll("#bits input")) box.checked = on;
  search();
}

function step(d) {
  const sel = $("image-select");
  const i = Math.min(Math.max(Number(sel.value) + d, 0), CONFIG.images.length - 1);
  sel.value = String(i);
  search();
}

function clearResults() {
  $("result").hidden = true;
  for (const id of ["posebytes", "matches", "mocap"]) $(id).replaceChildren();
  document.querySelector("#query-bits thead tr").replaceChildren();
  document.querySelector("#query-bits tbody").replaceChildren();
  $("query-image").removeAttribute("src");
  $("query-name").textContent = "";
  $("mocap-message").textContent = "";
}

async function search() {
  const seq = ++SEQ;
  const i = $("image-select").value;
  const bits = chosenBits();
  $("bit-count").textContent = String(bits.length);
  $("error").textContent = "";
  clearResults(); // never show the results of another query under this one
  document.body.dataset.state = "searching";
  if (!bits.length) {
    $("error").textContent = "Choose at least one posebit.";
    document.body.dataset.state = "invalid";
    return;
  }
  history.replaceState(null, "", queryUrl(i, bits));
  $("status").textContent = "Searching…";
  let r, d;
  try {
    r = await fetch(`/api/retrieval?image=${i}&bits=${encodeURIComponent(bits.join(","))}`);
    d = await r.json();
  } catch (e) {
    if (seq !== SEQ) return;
    $("status").textContent = "";
    $("error").textContent = "The server is unreachable: " + e;
    document.body.dataset.state = "error";
    return;
  }
  if (seq !== SEQ) return; // a newer search started meanwhile
  $("status").textContent = "";
  if (!r.ok) { $("error").textContent = d.error; document.body.dataset.state = "error"; return; }
  show(d, bits);
  document.body.dataset.state = "done";
}

function show(d, bits) {
  $("result").hidden = false;
  $("query-image").src = d.url;
  $("query-name").textContent = d.image;
  // the posebits as yes/no with their questions: the query's answers, then the posebyte(s)
  // it is matched by (with unknown answers, the completions the search assumes)
  const head = document.querySelector("#query-bits thead tr");
  head.appendChild(el("th", {}, "question (posebit)"));
  head.appendChild(el("th", {}, "this image"));
  const many = d.posebytes.length > 1 || !d.complete;
  if (many) d.posebytes.forEach((p) => head.appendChild(el("th", {}, `posebyte ${p.rank + 1}`)));
  const tb = document.querySelector("#query-bits tbody");
  d.posebits.forEach((name, k) => {
    const v = d.bits[name];
    const tr = el("tr", { class: v === null ? "unknown" : "" });
    tr.appendChild(el("td", {}, QUESTION[name] || name));
    tr.appendChild(el("td", { class: "yn " + word(v) }, word(v)));
    if (many) {
      for (const p of d.posebytes) {
        const b = p.bits[k] === "1";
        tr.appendChild(el("td", { class: "yn " + word(b) + (v === null ? " assumed" : "") }, word(b)));
      }
    }
    tb.appendChild(tr);
  });
  const ul = $("posebytes");
  for (const p of d.posebytes) {
    const text = d.complete
      ? `Posebyte of this image: ${plural(p.count, "other image")} answered every chosen question the same way.`
      : `Posebyte ${p.rank + 1} (this image's answers with the unknown ones as in column ` +
        `"posebyte ${p.rank + 1}"): ${plural(p.count, "image")}.`;
    ul.appendChild(el("li", {}, text));
  }
  const grid = $("matches");
  if (!d.matches.length) {
    grid.appendChild(el("p", { class: "hint" },
      `No other image with these answers (${plural(d.candidates, "image")} ` +
      `${d.candidates === 1 ? "has" : "have"} all chosen posebits answered).`));
  }
  for (const m of d.matches) {
    // the link keeps the query's posebits: a click searches with the same questions
    const a = el("a", { href: queryUrl(m.index, bits), class: "match rank" + m.rank, "data-image": m.image });
    a.appendChild(el("img", { src: m.url, alt: m.image }));
    a.appendChild(el("span", {}, many ? `${m.image} (posebyte ${m.rank + 1})` : m.image));
    grid.appendChild(a);
  }
  $("mocap-message").textContent = d.mocap.message;
  const mg = $("mocap");
  for (const c of d.mocap.classes) {
    if (!c.poses.length) mg.appendChild(el("p", { class: "hint" }, `Posebyte ${c.rank + 1}: no MoCap pose has it.`));
    for (const p of c.poses) {
      const f = el("figure", { class: "mocap-pose" });
      f.appendChild(el("img", { src: p.png, alt: `MoCap pose from ${p.source}` }));
      f.appendChild(el("figcaption", {}, `posebyte ${c.rank + 1} · ${p.source} frame ${p.frame} (${plural(c.count, "pose")})`));
      mg.appendChild(f);
    }
  }
}

init().catch((e) => { $("error").textContent = "Could not start: " + e; });
