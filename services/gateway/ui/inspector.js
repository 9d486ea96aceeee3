// GuardAD decision inspector: plain JS, no build. Data comes from the inspector API with the API key
// (sessionStorage) as a Bearer header; live updates are read from the event stream with fetch, so the key
// never goes into a URL. All data is put into the page as text (textContent), never as HTML.
"use strict";

(() => {
  const KEY_STORE = "guardad.apiKey";
  const body = document.body;
  const authRequired = body.dataset.auth === "required";
  const sessionId = body.dataset.session || null;
  const $ = (id) => document.getElementById(id);
  const PALETTE = ["#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
    "#7f7f7f", "#bcbd22"];
  const CLASS_COLOURS = { pedestrian: "#e6194b", cyclist: "#f58231", car: "#4363d8", bus: "#3cb44b",
    truck: "#911eb4", motorcycle: "#42d4f4", vehicle: "#4363d8" };
  const LIGHT_COLOURS = { red: "#ff2020", yellow: "#ffd000", green: "#20c040", red_left_arrow: "#ff2020",
    unknown: "#bbbbbb", none: "#bbbbbb" };

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") node.className = v;
      else if (k === "text") node.textContent = v;
      else node.setAttribute(k, v);
    }
    for (const child of children) {
      if (child === null || child === undefined) continue;
      node.append(typeof child === "string" ? document.createTextNode(child) : child);
    }
    return node;
  }

  function apiKey() { return sessionStorage.getItem(KEY_STORE); }

  function headers() {
    const key = apiKey();
    return authRequired && key ? { authorization: "Bearer " + key } : {};
  }

  class AuthError extends Error {}

  async function api(path, asBlob) {
    const r = await fetch(path, { headers: headers(), cache: "no-store" });
    if (r.status === 401 || r.status === 403) throw new AuthError(r.status === 403 ? "unknown API key" : "API key needed");
    if (!r.ok) {
      let detail = r.statusText;
      try { detail = (await r.json()).detail; } catch (_) { /* not JSON */ }
      throw new Error(`${path}: ${r.status} ${detail}`);
    }
    return asBlob ? r.blob() : r.json();
  }

  function showError(err) {
    if (err instanceof AuthError) { askKey(err.message); return; }
    const box = $("error");
    box.textContent = String(err.message || err);
    box.hidden = false;
  }

  function askKey(message) {
    sessionStorage.removeItem(KEY_STORE);
    $("content").hidden = true;
    $("login").hidden = false;
    $("logout").hidden = true;
    const e = $("login-error");
    e.hidden = !message;
    e.textContent = message || "";
    $("key").focus();
  }

  const fmtAction = (a) => (a ? `${a.lateral} / ${a.longitudinal}` : "—");
  const fmtTime = (t) => new Date(t * 1000).toLocaleTimeString([], { hour12: false });
  const pct = (p) => p.toFixed(2);

  // --- sessions list --------------------------------------------------------------------------------------
  async function loadSessions() {
    const data = await api("/v1/sessions?limit=100");
    const tbody = $("sessions").querySelector("tbody");
    tbody.replaceChildren(...data.sessions.map((s) => el("tr", { "data-session": s.session_id },
      el("td", {}, el("a", { href: "/ui/sessions/" + encodeURIComponent(s.session_id), text: s.session_id })),
      el("td", { text: String(s.steps) }),
      el("td", { class: s.violations ? "bad" : "", text: String(s.violations) }),
      el("td", { text: String(s.revisions) }),
      el("td", { class: s.fallbacks ? "warn" : "", text: String(s.fallbacks) }),
      el("td", { text: String(s.degraded) }),
      el("td", { text: s.last_seq === null ? "—" : String(s.last_seq) }),
      el("td", { text: s.last_at ? fmtTime(s.last_at) : "—" }))));
    $("empty").hidden = data.sessions.length > 0;
  }

  // --- one session ----------------------------------------------------------------------------------------
  const entries = new Map(); // key seq:trace -> entry
  let shownFrame = null;

  function entryKey(e) { return `${e.seq}:${e.trace_id}`; }

  function violatedCell(d) {
    if (!d.violated.length) return el("td", { class: "muted", text: d.base_action_error ? "unparseable answer" : "—" });
    const list = el("ul", { class: "violated" });
    for (const v of d.violated) {
      list.append(el("li", {},
        el("span", { class: "constraint " + (v.hard ? "hard" : "soft"), text: v.constraint }),
        el("span", { class: "prob", text: ` p=${pct(v.probability)}${v.hard ? " hard" : " soft"}` }),
        el("div", { class: "because" }, "because ", ...v.because.flatMap((b, i) => [i ? " , " : "", el("code", { text: b })])),
        el("div", { class: "reason", text: v.reason })));
    }
    if (d.base_action_error) list.append(el("li", { class: "warn", text: "answer: " + d.base_action_error }));
    return el("td", {}, list);
  }

  function latencyCell(lat) {
    const order = ["perception", "logic", "revision", "total"];
    const names = Object.keys(lat).sort((a, b) => (order.indexOf(a) + 99) % 99 - (order.indexOf(b) + 99) % 99);
    return el("td", { class: "latency" }, ...names.map((k) => el("div", {},
      el("span", { class: "stage", text: k }), " " + lat[k].toFixed(1))));
  }

  function row(e) {
    const d = e.decision;
    const cls = ["step"];
    if (d.violation) cls.push("violation");
    if (d.revised) cls.push("revised");
    const base = d.base_action ? fmtAction(d.base_action) : "unparsed";
    const proposed = el("td", {}, el("div", { text: base }), e.step.action_text ? el("div", { class: "muted small", text: e.step.action_text }) : null);
    const strategy = el("td", {}, el("span", { class: "tag", text: d.strategy }),
      e.fallback_reason ? el("div", { class: "warn small", text: "fallback: " + e.fallback_reason }) : null,
      d.degraded ? el("div", { class: "warn small", text: "degraded" }) : null,
      e.resubmit ? el("div", { class: "small", text: "resubmit" }) : null);
    const frame = el("td", {});
    if (e.frame) {
      const b = el("button", { type: "button", class: "show-frame", text: "show" });
      b.addEventListener("click", () => showFrame(e.seq));
      frame.append(b);
    }
    const env = [e.step.traffic_light !== "none" ? "light " + e.step.traffic_light : null, ...e.step.signs,
      e.step.entities ? e.step.entities + " entities" : null].filter(Boolean).join(" · ");
    return el("tr", { class: cls.join(" "), "data-seq": String(e.seq) },
      el("td", { class: "seq" }, el("b", { text: String(e.seq) }), env ? el("div", { class: "muted small", text: env }) : null),
      el("td", { text: fmtTime(e.at) }),
      proposed,
      el("td", { class: d.revised ? "final changed" : "final", text: fmtAction(d.action) }),
      el("td", { class: d.violation ? "delta bad" : "delta", text: d.violation ? "1" : "0" }),
      violatedCell(d),
      el("td", { class: "prompt", text: d.prompt || "—" }),
      strategy,
      latencyCell(d.latency_ms),
      frame);
  }

  function renderSummary() {
    const all = [...entries.values()];
    const n = (f) => all.filter(f).length;
    const chips = [["steps", all.length], ["violations", n((e) => e.decision.violation)],
      ["revisions", n((e) => e.decision.revised)], ["fallbacks", n((e) => e.fallback_reason)],
      ["degraded", n((e) => e.decision.degraded)]];
    $("summary").replaceChildren(...chips.map(([k, v]) => el("span", { class: "chip", "data-count": k },
      el("b", { text: String(v) }), " " + k)));
  }

  function renderChart() {
    const all = [...entries.values()].sort((a, b) => a.seq - b.seq || a.at - b.at);
    const ever = new Set();
    for (const e of all) for (const c of e.decision.state) if (c.active) ever.add(c.constraint);
    for (const e of all) for (const v of e.decision.violated) ever.add(v.constraint);
    const box = $("chart");
    const NS = "http://www.w3.org/2000/svg";
    const svgEl = (tag, attrs) => { const n = document.createElementNS(NS, tag); for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, v); return n; };
    if (!all.length || !ever.size) {
      box.replaceChildren(el("p", { class: "hint", text: all.length ? "No constraint was active in this session." : "No decisions yet." }));
      return;
    }
    const W = 560, H = 220, L = 40, R = 10, T = 10, B = 28;
    const svg = svgEl("svg", { viewBox: `0 0 ${W} ${H}`, width: "100%", role: "img", "aria-label": "constraint probabilities over time", id: "zhat-chart" });
    const x = (i) => L + (all.length === 1 ? (W - L - R) / 2 : (i * (W - L - R)) / (all.length - 1));
    const y = (p) => T + (1 - p) * (H - T - B);
    for (const p of [0, 0.25, 0.5, 0.75, 1]) {
      svg.append(svgEl("line", { x1: L, x2: W - R, y1: y(p), y2: y(p), class: p === 0.5 ? "threshold" : "gridline" }));
      const t = svgEl("text", { x: L - 6, y: y(p) + 4, class: "axis", "text-anchor": "end" }); t.textContent = p.toFixed(2); svg.append(t);
    }
    const step = Math.max(1, Math.ceil(all.length / 10));
    all.forEach((e, i) => {
      if (i % step) return;
      const t = svgEl("text", { x: x(i), y: H - 8, class: "axis", "text-anchor": "middle" }); t.textContent = String(e.seq); svg.append(t);
    });
    const legend = el("div", { class: "legend" });
    [...ever].sort().forEach((c, k) => {
      const colour = PALETTE[k % PALETTE.length];
      const pts = all.map((e, i) => { const s = e.decision.state.find((z) => z.constraint === c); return [x(i), y(s ? s.probability : 0)]; });
      svg.append(svgEl("polyline", { points: pts.map((p) => p.join(",")).join(" "), fill: "none", stroke: colour, "stroke-width": 2, "data-constraint": c }));
      for (const [px, py] of pts) svg.append(svgEl("circle", { cx: px, cy: py, r: 2.5, fill: colour }));
      legend.append(el("span", { class: "key" }, el("i", { "data-colour": colour }), c));
    });
    box.replaceChildren(svg, legend);
    // Colours via CSSOM (inline style attributes would need 'unsafe-inline' in the CSP).
    for (const i of legend.querySelectorAll("i")) i.style.background = i.dataset.colour;
  }

  function addEntry(e, live) {
    const k = entryKey(e);
    if (entries.has(k)) return;
    entries.set(k, e);
    const tbody = $("timeline").querySelector("tbody");
    const r = row(e);
    if (live) r.classList.add("fresh");
    tbody.prepend(r);
    $("empty").hidden = true;
  }

  async function showFrame(seq) {
    const overlay = await api(`/v1/sessions/${encodeURIComponent(sessionId)}/frames/${seq}/overlay`);
    let image = null;
    if (overlay.image_stored) {
      const blob = await api(`/v1/sessions/${encodeURIComponent(sessionId)}/frames/${seq}`, true);
      image = await createImageBitmap(blob);
    }
    drawFrame(overlay, image);
    shownFrame = seq;
  }

  function drawFrame(ov, image) {
    $("frame-card").hidden = false;
    $("frame-title").textContent = `seq ${ov.seq}` + (ov.model ? ` · ${ov.model}` : "");
    const canvas = $("frame-canvas");
    const w = image ? image.width : ov.image_width || 640;
    const h = image ? image.height : ov.image_height || 360;
    canvas.width = w;
    canvas.height = h;
    const ctx = canvas.getContext("2d");
    if (image) ctx.drawImage(image, 0, 0);
    else { ctx.fillStyle = "#333"; ctx.fillRect(0, 0, w, h); }
    const lw = Math.max(2, Math.round(w / 250));
    const font = Math.max(14, Math.round(w / 30));
    ctx.font = `bold ${font}px sans-serif`;
    ctx.textBaseline = "top";
    let boxes = 0;
    const label = (text, x, y, colour) => {
      const tw = ctx.measureText(text).width + 8;
      const ty = Math.max(0, y - font - 6);
      x = Math.max(0, Math.min(x, w - tw));  // keep the label inside the frame
      ctx.fillStyle = colour; ctx.fillRect(x, ty, tw, font + 6);
      ctx.fillStyle = "#fff"; ctx.fillText(text, x + 4, ty + 3);
    };
    for (const ent of ov.entities) {
      if (!ent.box) continue;
      const [x1, y1, x2, y2] = ent.box;
      const colour = CLASS_COLOURS[ent.class] || "#ffe119";
      ctx.lineWidth = lw; ctx.strokeStyle = colour; ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
      const parts = [ent.class, ent.region ? ent.region.replace("_", " ") : null, ent.score !== null && ent.score !== undefined ? ent.score.toFixed(2) : null];
      label(parts.filter(Boolean).join(" · "), x1, y1, colour);
      boxes += 1;
    }
    for (const light of ov.traffic_lights) {
      const [x1, y1, x2, y2] = light.box;
      const colour = LIGHT_COLOURS[light.colour] || "#bbbbbb";
      ctx.lineWidth = lw + 1; ctx.strokeStyle = colour; ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
      label("light " + light.colour, x1, y1, colour);
      boxes += 1;
    }
    // The governing light, top left.
    const badge = `traffic light: ${ov.traffic_light}`;
    ctx.font = `bold ${font}px sans-serif`;
    const bw = ctx.measureText(badge).width + 16;
    ctx.fillStyle = "rgba(0,0,0,0.7)"; ctx.fillRect(8, 8, bw, font + 12);
    ctx.fillStyle = LIGHT_COLOURS[ov.traffic_light] || "#fff"; ctx.fillText(badge, 16, 14);
    canvas.dataset.boxes = String(boxes);
    canvas.dataset.seq = String(ov.seq);
    const legend = $("frame-legend");
    legend.replaceChildren(...[
      el("span", { text: `${ov.entities.length} entities · ${ov.traffic_lights.length} traffic lights · governing light ${ov.traffic_light}` }),
      ov.signs.length ? el("span", { text: "signs: " + ov.signs.join(", ") }) : null,
      ov.image_stored ? null : el("span", { class: "warn", text: `image over the size cap (${ov.image_bytes} bytes): overlay only` }),
    ].filter(Boolean));
  }

  function refresh() {
    renderSummary();
    renderChart();
  }

  async function loadSession() {
    const data = await api(`/v1/sessions/${encodeURIComponent(sessionId)}/decisions`);
    for (const e of data.decisions) addEntry(e, false);
    $("empty").hidden = entries.size > 0;
    refresh();
    const withFrame = data.decisions.filter((e) => e.frame);
    if (withFrame.length && shownFrame === null) await showFrame(withFrame[withFrame.length - 1].seq).catch(() => {});
  }

  async function follow() {
    // Server-sent events over fetch (EventSource cannot send the Authorization header).
    for (;;) {
      try {
        const r = await fetch(`/v1/sessions/${encodeURIComponent(sessionId)}/events`, { headers: { ...headers(), accept: "text/event-stream" }, cache: "no-store" });
        if (r.status === 401 || r.status === 403) { askKey("API key needed"); return; }
        if (!r.ok || !r.body) throw new Error("event stream: " + r.status);
        $("live").hidden = false;
        const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
        let buffer = "";
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buffer += value;
          let cut;
          while ((cut = buffer.indexOf("\n\n")) >= 0) {
            const block = buffer.slice(0, cut);
            buffer = buffer.slice(cut + 2);
            let event = "message", data = "";
            for (const line of block.split("\n")) {
              if (line.startsWith("event:")) event = line.slice(6).trim();
              else if (line.startsWith("data:")) data += line.slice(5).trim();
            }
            if (event === "decision") {
              const e = JSON.parse(data);
              addEntry(e, true);
              refresh();
              if (e.frame) showFrame(e.seq).catch(() => {});
            } else if (event === "lagged") {
              await loadSession();
            }
          }
        }
      } catch (err) {
        if (err instanceof AuthError) { askKey(err.message); return; }
      }
      $("live").hidden = true;
      await new Promise((ok) => setTimeout(ok, 2000));
      await loadSession().catch(() => {});
    }
  }

  async function start() {
    $("login").hidden = true;
    $("content").hidden = false;
    $("error").hidden = true;
    $("logout").hidden = !authRequired;
    try {
      if (sessionId === null) {
        await loadSessions();
        setInterval(() => loadSessions().catch(showError), 5000);
      } else {
        await loadSession();
        follow();
      }
    } catch (err) {
      showError(err);
    }
  }

  $("login").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const key = $("key").value.trim();
    if (!key) return;
    sessionStorage.setItem(KEY_STORE, key);
    $("key").value = "";
    start();
  });
  $("logout").addEventListener("click", () => askKey(""));

  if (authRequired && !apiKey()) askKey("");
  else start();
})();
