// clash report: sorting and filtering the episode table (index.html) and stepping through
// the decisions of an episode (episodes/ID.html). Plain JavaScript, no libraries; works
// from file://.
"use strict";

function setupTable() {
  const table = document.getElementById("episodes");
  if (!table) return;
  const body = table.tBodies[0];
  const filter = document.getElementById("filter");
  const shown = document.getElementById("shown");
  const heads = Array.from(table.tHead.rows[0].cells);
  let sortCol = 0;
  let ascending = true;
  function value(row, col) {
    return parseFloat(row.cells[col].dataset.v);
  }
  function apply() {
    const rows = Array.from(body.rows);
    rows.sort((a, b) => {
      const d = value(a, sortCol) - value(b, sortCol);
      return (ascending ? d : -d) || value(a, 0) - value(b, 0);
    });
    for (const r of rows) body.appendChild(r);
    const want = filter ? filter.value : "all";
    let n = 0;
    for (const r of rows) {
      const ok = want === "all" || (want === "success") === (r.dataset.success === "true");
      r.hidden = !ok;
      if (ok) n += 1;
    }
    if (shown) shown.textContent = n + " of " + rows.length + " episodes";
    heads.forEach((h, i) => {
      h.classList.toggle("asc", i === sortCol && ascending);
      h.classList.toggle("desc", i === sortCol && !ascending);
    });
  }
  heads.forEach((h, i) => {
    h.addEventListener("click", () => {
      if (sortCol === i) ascending = !ascending;
      else {
        sortCol = i;
        ascending = true;
      }
      apply();
    });
  });
  if (filter) filter.addEventListener("change", apply);
  apply();
}

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const k in attrs || {}) e.setAttribute(k, attrs[k]);
  if (text !== undefined) e.textContent = text;
  return e;
}

function setupSteps() {
  const data = document.getElementById("decisions");
  const slider = document.getElementById("slider");
  if (!data || !slider) return;
  const steps = JSON.parse(data.textContent);
  const actionsEl = document.getElementById("actions");
  const actions = actionsEl ? JSON.parse(actionsEl.textContent) : [];
  // "FORWARD ×3, LEFT ×2": runs of equal actions.
  function runs(list) {
    const out = [];
    for (const a of list) {
      if (out.length && out[out.length - 1][0] === a) out[out.length - 1][1] += 1;
      else out.push([a, 1]);
    }
    return out.map(([a, n]) => (n > 1 ? a + " ×" + n : a)).join(", ");
  }
  const out = document.getElementById("step");
  const number = document.getElementById("step-no");
  const overlay = document.getElementById("overlay");
  const marks = document.getElementById("step-marks");
  const svgNs = "http://www.w3.org/2000/svg";
  function toPx(p) {
    const ox = parseFloat(overlay.dataset.originX);
    const oz = parseFloat(overlay.dataset.originZ);
    const ppm = parseFloat(overlay.dataset.ppm);
    return [(p[0] - ox) * ppm, (p[1] - oz) * ppm];
  }
  function show(i) {
    const s = steps[i];
    slider.value = String(i);
    number.textContent = String(i + 1);
    out.replaceChildren();
    // The panoramic visual prompt: only this decision's image is fetched (on show).
    if (s.pvp) {
      const fig = el("figure", { class: "pvp" });
      fig.appendChild(el("img", { src: "../" + s.pvp, alt: "panoramic visual prompt, decision " + (i + 1), id: "pvp" }));
      fig.appendChild(el("figcaption", {}, s.asked ? "The panoramic visual prompt of the question to the large model (the set's visible candidates marked)." : "The panorama as the visual prompt draws it, every visible candidate marked (the large model was not asked)."));
      out.appendChild(fig);
    } else {
      out.appendChild(el("p", { class: "nopvp" }, "No visual prompt recorded for this decision (clash eval --trace-pvp)."));
    }
    const t = el("table", { class: "probs" });
    const head = el("tr");
    for (const h of ["candidate", "RSMP p", "", "in set", "fused p", ""]) head.appendChild(el("th", {}, h));
    t.appendChild(head);
    s.candidates.forEach((c, k) => {
      const r = el("tr", { "data-candidate": c });
      if (c === s.choice) r.classList.add("chosen");
      r.appendChild(el("td", {}, c));
      const p = s.rsmp_probs[k] || 0;
      r.appendChild(el("td", { class: "p" }, p.toFixed(3)));
      const bar = el("td");
      bar.appendChild(el("span", { class: "bar", style: "width:" + (100 * p).toFixed(1) + "px" }));
      r.appendChild(bar);
      r.appendChild(el("td", {}, s.set.includes(c) ? "yes" : ""));
      const f = s.fused_probs[k] || 0;
      r.appendChild(el("td", { class: "p" }, f.toFixed(3)));
      const fbar = el("td");
      fbar.appendChild(el("span", { class: "bar fused", style: "width:" + (100 * f).toFixed(1) + "px" }));
      r.appendChild(fbar);
      t.appendChild(r);
    });
    out.appendChild(t);
    const facts = el("table", { class: "kv" });
    function fact(k, v) {
      const r = el("tr");
      r.appendChild(el("th", {}, k));
      r.appendChild(el("td", {}, v));
      facts.appendChild(r);
    }
    const tau = out.dataset.tau;
    fact("conformal set", "{" + s.set.join(", ") + "} (size " + s.set.length + (tau ? ", τ = " + parseFloat(tau).toFixed(3) : "") + ")");
    fact("large model asked", s.asked ? "yes" : "no (singleton set)");
    if (s.asked) {
      fact("its decision", s.rlmr_decision === null ? "none" : s.rlmr_decision);
      fact("its confidence", s.rlmr_confidence === null ? "none" : s.rlmr_confidence.toFixed(2));
      if (s.fallback) fact("fallback", s.fallback);
    }
    fact("α", s.alpha.toFixed(2));
    fact("choice", s.choice);
    const acts = actions[i];
    fact("then, until the next decision", acts === null || acts === undefined ? "unknown (no pose in the trace)" : acts.length ? runs(acts) + " (" + acts.length + " actions)" : "none");
    out.appendChild(facts);
    if (s.asked && s.rlmr_text) {
      out.appendChild(el("h3", {}, "The large model's answer"));
      out.appendChild(el("pre", { class: "answer" }, s.rlmr_text));
    }
    if (marks && overlay) {
      marks.replaceChildren();
      // The topological map at this decision: edges, visited nodes, ghosts.
      if (s.map) {
        const at = {};
        for (const [id, p] of s.map.nodes.concat(s.map.ghosts)) at[id] = toPx(p);
        function edge(a, b, cls) {
          if (!at[a] || !at[b]) return;
          const l = document.createElementNS(svgNs, "line");
          l.setAttribute("x1", at[a][0].toFixed(1));
          l.setAttribute("y1", at[a][1].toFixed(1));
          l.setAttribute("x2", at[b][0].toFixed(1));
          l.setAttribute("y2", at[b][1].toFixed(1));
          l.setAttribute("class", cls);
          marks.appendChild(l);
        }
        for (const [a, b] of s.map.edges) edge(a, b, "edge");
        for (const [a, b] of s.map.ghost_edges) edge(a, b, "ghost-edge");
        for (const [kind, list] of [["node", s.map.nodes], ["ghost", s.map.ghosts]]) {
          for (const [id, p] of list) {
            const [x, y] = toPx(p);
            const c = document.createElementNS(svgNs, "circle");
            c.setAttribute("cx", x.toFixed(1));
            c.setAttribute("cy", y.toFixed(1));
            c.setAttribute("r", kind === "node" ? "3.5" : "3");
            c.setAttribute("class", kind);
            const t = document.createElementNS(svgNs, "title");
            t.textContent = id;
            c.appendChild(t);
            marks.appendChild(c);
          }
        }
      }
      (s.candidate_positions || []).forEach((p, k) => {
        if (!p) return;
        const [x, y] = toPx(p);
        const c = document.createElementNS(svgNs, "circle");
        c.setAttribute("cx", x.toFixed(1));
        c.setAttribute("cy", y.toFixed(1));
        c.setAttribute("r", (3 + 9 * (s.fused_probs[k] || 0)).toFixed(1));
        c.setAttribute("class", s.candidates[k] === s.choice ? "cand chosen" : "cand");
        marks.appendChild(c);
      });
      if (s.pose) {
        const [x, y] = toPx([s.pose[0], s.pose[1]]);
        const c = document.createElementNS(svgNs, "circle");
        c.setAttribute("cx", x.toFixed(1));
        c.setAttribute("cy", y.toFixed(1));
        c.setAttribute("r", "6");
        c.setAttribute("class", "robot");
        marks.appendChild(c);
      }
    }
  }
  slider.addEventListener("input", () => show(parseInt(slider.value, 10)));
  document.addEventListener("keydown", (e) => {
    const i = parseInt(slider.value, 10);
    if (e.key === "ArrowRight" && i + 1 < steps.length) show(i + 1);
    if (e.key === "ArrowLeft" && i > 0) show(i - 1);
  });
  show(0);
}

setupTable();
setupSteps();
