// Retrieval view (thesis Fig. 6.13, Fig. 6.15): images and MoCap poses sharing a posebyte.
// All text from the server is inserted with textContent, never as HTML.
"use strict";

const $ = (id) => document.getElementById(id);
let CONFIG = null;

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function chosenBits() {
  return [...document.querySelectorAll("#bits input:checked")].map((c) => c.value);
}

async function init() {
  CONFIG = await (await fetch("/api/config")).json();
  const sel = $("image-select");
  CONFIG.images.forEach((name, i) => sel.appendChild(el("option", { value: String(i) }, `${i + 1}. ${name}`)));
  const params = new URLSearchParams(location.search);
  const first = new Set(params.has("bits") ? params.get("bits").split(",") : CONFIG.pages[0]);
  for (const b of CONFIG.posebits) {
    const lab = el("label", { class: "bit" });
    const box = el("input", { type: "checkbox", value: b.name });
    box.checked = first.has(b.name);
    box.addEventListener("change", () => { $("bit-count").textContent = String(chosenBits().length); });
    lab.appendChild(box);
    lab.appendChild(document.createTextNode(" " + b.question + " "));
    lab.appendChild(el("code", {}, b.name));
    $("bits").appendChild(lab);
  }
  $("bit-count").textContent = String(chosenBits().length);
  if (params.has("image")) sel.value = params.get("image");
  $("query").addEventListener("submit", (ev) => { ev.preventDefault(); search(); });
  sel.addEventListener("change", search);
  $("prev-image").addEventListener("click", () => step(-1));
  $("next-image").addEventListener("click", () => step(1));
  if (CONFIG.images.length) search();
  else $("error").textContent = "No images.";
}

function step(d) {
  const sel = $("image-select");
  const i = Math.min(Math.max(Number(sel.value) + d, 0), CONFIG.images.length - 1);
  sel.value = String(i);
  search();
}

async function search() {
  const i = $("image-select").value;
  const bits = chosenBits();
  $("error").textContent = "";
  if (!bits.length) { $("error").textContent = "Choose at least one posebit."; return; }
  const r = await fetch(`/api/retrieval?image=${i}&bits=${encodeURIComponent(bits.join(","))}`);
  const d = await r.json();
  if (!r.ok) { $("error").textContent = d.error; return; }
  show(d);
}

function show(d) {
  $("result").hidden = false;
  $("query-image").src = d.url;
  $("query-name").textContent = d.image;
  const tb = document.querySelector("#query-bits tbody");
  tb.replaceChildren();
  for (const name of d.posebits) {
    const v = d.bits[name];
    const tr = el("tr", { class: v === null ? "unknown" : "" });
    tr.appendChild(el("td", {}, CONFIG.posebits.find((b) => b.name === name).question));
    tr.appendChild(el("td", {}, v === null ? "unknown" : v ? "yes" : "no"));
    tb.appendChild(tr);
  }
  const ul = $("posebytes");
  ul.replaceChildren();
  const head = d.complete ? "Posebyte" : "Query incomplete; top completions";
  for (const p of d.posebytes) {
    ul.appendChild(el("li", {}, `${head} #${p.rank + 1}: ${p.bits} (${p.count} image(s), bit 1 = first posebit)`));
  }
  const grid = $("matches");
  grid.replaceChildren();
  if (!d.matches.length) {
    grid.appendChild(el("p", { class: "hint" },
      `No other image with these labels (${d.candidates} image(s) have all chosen posebits answered).`));
  }
  for (const m of d.matches) {
    const a = el("a", { href: `/retrieval?image=${m.index}`, class: "match rank" + m.rank, "data-image": m.image });
    a.appendChild(el("img", { src: m.url, alt: m.image }));
    a.appendChild(el("span", {}, `${m.image} (posebyte #${m.rank + 1})`));
    grid.appendChild(a);
  }
  $("mocap-message").textContent = d.mocap.message;
  const mg = $("mocap");
  mg.replaceChildren();
  for (const c of d.mocap.classes) {
    if (!c.poses.length) mg.appendChild(el("p", { class: "hint" }, `Posebyte #${c.rank + 1}: no MoCap pose has it.`));
    for (const p of c.poses) {
      const f = el("figure", { class: "mocap-pose" });
      f.appendChild(el("img", { src: p.png, alt: `MoCap pose from ${p.source}` }));
      f.appendChild(el("figcaption", {}, `#${c.rank + 1} · ${p.source} frame ${p.frame} (${c.count} poses)`));
      mg.appendChild(f);
    }
  }
}

init().catch((e) => { $("error").textContent = "Could not start: " + e; });
