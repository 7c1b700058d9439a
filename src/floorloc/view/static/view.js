// floorloc's live view: draws what the server sends (see floorloc/view/encode.py for the messages).
"use strict";
(function () {
  const canvas = document.getElementById("floor");
  const zcanvas = document.getElementById("zoom");
  let ctx = canvas.getContext("2d");  // line() and ellipse() draw on ctx: the inset swaps it for its own
  const $ = (id) => document.getElementById(id);
  const state = { scene: null, frame: null, particles: new Float32Array(0), trail: [], truth: [], received: 0,
                  connected: false, paused: false, ws: null, retry: 500 };
  window.floorlocView = state;  // for tests and the curious

  function connect() {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
    ws.binaryType = "arraybuffer";
    state.ws = ws;
    ws.onopen = () => { state.connected = true; state.retry = 500; $("conn").textContent = "connected";
                        $("conn").className = "up"; };
    ws.onclose = () => {
      state.connected = false; $("conn").textContent = "disconnected: reconnecting…"; $("conn").className = "down";
      setTimeout(connect, state.retry); state.retry = Math.min(state.retry * 2, 4000);
    };
    ws.onerror = () => ws.close();
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") { text(JSON.parse(ev.data)); } else { binary(ev.data); }
    };
  }

  function text(msg) {
    if (msg.type === "scene") {
      state.scene = msg; $("title").textContent = msg.title || "floorloc";
      if (msg.duration) { $("seek").max = msg.duration; }
      $("controls").style.display = msg.duration ? "flex" : "none";
    } else if (msg.type === "trail") {
      state.trail = msg.trail || []; state.truth = msg.truth || [];
    }
    draw();
  }

  function binary(buf) {
    const view = new DataView(buf);
    const n = view.getUint32(0, true);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
    const start = 4 + n + ((4 - ((4 + n) % 4)) % 4);
    state.particles = new Float32Array(buf, start, (buf.byteLength - start) / 4);
    if (header.reset) { state.trail = []; state.truth = []; }
    state.trail.push([header.pose[0], header.pose[1]]);
    if (header.truth) { state.truth.push([header.truth[0], header.truth[1]]); }
    if (state.trail.length > 600) { state.trail.shift(); }
    if (state.truth.length > 600) { state.truth.shift(); }
    state.frame = header; state.received += 1;
    status(header);
    if (!state.pending) { state.pending = true; requestAnimationFrame(() => { state.pending = false; draw(); }); }
  }

  const fmt = (v, d) => (v === null || v === undefined) ? "–" : Number(v).toFixed(d);

  function status(h) {
    const s = h.status || {};
    $("s-t").textContent = fmt(h.t, 2) + " s";
    $("s-frame").textContent = h.k;
    $("s-received").textContent = state.received;
    $("s-rate").textContent = fmt(s.rate, 1) + " Hz";
    $("s-dropped").textContent = s.dropped;
    $("s-skipped").textContent = s.skipped;
    const f = s.faults || {};
    $("s-faults").textContent = Object.keys(f).length ? Object.keys(f).map((k) => k + " " + f[k]).join(", ") : "none";
    $("s-chi2").textContent = fmt(h.chi2, 1);
    $("s-ess").textContent = fmt(h.ess, 0);
    $("s-n").textContent = h.n;
    $("s-mass").textContent = h.mass === null ? "–" : fmt(h.mass, 2) + " kg";
    $("s-reloc").textContent = (h.relocalized ? "YES" : "no") + " (" + (s.relocalizations || 0) + " so far)";
    $("s-pose").textContent = fmt(h.pose[0], 4) + ", " + fmt(h.pose[1], 4) + " m, " +
      fmt(h.pose[2] * 180 / Math.PI, 1) + "°";
    const sxy = (h.cov[0] !== null && h.cov[2] !== null) ? Math.sqrt(h.cov[0] + h.cov[2]) * 1e3 : null;
    $("s-std").textContent = fmt(sxy, 2) + " mm";
    $("s-err").textContent = h.truth ? fmt(Math.hypot(h.pose[0] - h.truth[0], h.pose[1] - h.truth[1]) * 1e3, 2) + " mm" : "–";
    $("s-mode").textContent = s.mode;
    const known = ["rate", "dropped", "skipped", "faults", "relocalizations", "mode"];
    const extra = Object.keys(s).filter((k) => !known.includes(k)).map((k) => k + " " + s[k]);
    $("s-extra").textContent = extra.length ? extra.join(", ") : "–";
    // The server's mode, unless the button was just pressed (frames sent before it still arrive).
    if (performance.now() - (state.clicked || 0) > 500 || s.mode === "paused") { state.paused = s.mode === "paused"; }
    $("pause").textContent = state.paused ? "play" : "pause";
    if (!state.seeking) { $("seek").value = h.t - (state.scene && state.scene.t0 || 0); }
    $("seek-t").textContent = fmt(h.t, 1) + " s";
  }

  function transform() {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth * dpr, h = canvas.clientHeight * dpr;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    const [lx, ly] = state.scene.extent, m = 0.06 * Math.max(lx, ly);
    const s = Math.min(w / (lx + 2 * m), h / (ly + 2 * m));
    const ox = (w - s * lx) / 2, oy = (h + s * ly) / 2;
    return { s, X: (x) => ox + s * x, Y: (y) => oy - s * y };
  }

  function draw() {
    if (!state.scene || !state.scene.extent) { return; }
    const T = transform(), sc = state.scene, [lx, ly] = sc.extent;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = "#ece8df"; ctx.fillRect(T.X(0), T.Y(ly), T.s * lx, T.s * ly);
    ctx.strokeStyle = "#888"; ctx.lineWidth = 1;
    ctx.beginPath();  // panel seams
    for (let i = 1; i < sc.panels[0]; i++) { ctx.moveTo(T.X(i * sc.panel[0]), T.Y(0)); ctx.lineTo(T.X(i * sc.panel[0]), T.Y(ly)); }
    for (let j = 1; j < sc.panels[1]; j++) { ctx.moveTo(T.X(0), T.Y(j * sc.panel[1])); ctx.lineTo(T.X(lx), T.Y(j * sc.panel[1])); }
    ctx.stroke();
    ctx.lineWidth = 2; ctx.strokeStyle = "#555"; ctx.strokeRect(T.X(0), T.Y(ly), T.s * lx, T.s * ly);
    ctx.fillStyle = "#666";
    for (const [x, y] of sc.supports) { ctx.fillRect(T.X(x) - 4, T.Y(y) - 4, 8, 8); }
    const h = state.frame, bar = 0.08 * Math.max(lx, ly) * T.s;
    sc.sensors.forEach((s, i) => {
      const v = h && h.readings[i] !== null ? h.readings[i] / s.full : 0;
      const c = Math.max(-1, Math.min(1, v));
      ctx.fillStyle = c >= 0 ? "rgba(214,137,16," + (0.25 + 0.75 * c) + ")" : "rgba(120,40,160," + (0.25 - 0.75 * c) + ")";
      ctx.beginPath(); ctx.arc(T.X(s.x), T.Y(s.y), 6, 0, 2 * Math.PI); ctx.fill();
      ctx.fillRect(T.X(s.x) + 8, T.Y(s.y) - bar * Math.max(0, c), 5, bar * Math.abs(c));
      ctx.fillStyle = "#333"; ctx.font = "11px sans-serif"; ctx.fillText(s.id, T.X(s.x) + 15, T.Y(s.y) + 4);
    });
    ctx.fillStyle = "rgba(46,134,193,0.35)";  // particles
    const p = state.particles;
    for (let i = 0; i + 2 < p.length; i += 3) { ctx.fillRect(T.X(p[i]) - 1, T.Y(p[i + 1]) - 1, 2, 2); }
    line(T, state.truth, "#1e8449", 2);
    line(T, state.trail, "#c0392b", 1.5);
    if (!h) { return; }
    if (h.truth) { robot(T, h.truth, "#1e8449"); }
    robot(T, h.pose, "#c0392b");
    ellipse(T, h);
    inset(h);
  }

  // A second canvas about the estimate, 12 sigma across (1 mm to 10 cm, a 1-2-5 step): the cloud, the
  // ellipse and the truth at the scale the filter works at.
  function zoom(h) {
    const sxy = (h.cov[0] !== null && h.cov[2] !== null) ? Math.sqrt(Math.max(h.cov[0] + h.cov[2], 0)) : 0.01;
    const want = Math.min(Math.max(12 * sxy, 0.001), 0.1), steps = [1, 2, 5, 10];
    const e = Math.pow(10, Math.floor(Math.log10(want)));
    return e * steps.find((k) => k * e >= want - 1e-12);
  }
  function inset(h) {
    const main = ctx, dpr = window.devicePixelRatio || 1;
    const size = Math.round(zcanvas.clientWidth * dpr), ZOOM = zoom(h);
    if (zcanvas.width !== size) { zcanvas.width = size; zcanvas.height = size; }
    ctx = zcanvas.getContext("2d");
    const x0 = 0, y0 = 0, s = size / ZOOM;
    const [cx, cy] = h.pose;
    const I = { s, X: (x) => x0 + size / 2 + s * (x - cx), Y: (y) => y0 + size / 2 - s * (y - cy) };
    ctx.save();
    ctx.clearRect(0, 0, size, size);
    ctx.fillStyle = "rgba(46,134,193,0.35)";
    const p = state.particles;
    for (let i = 0; i + 2 < p.length; i += 3) { ctx.fillRect(I.X(p[i]) - 1, I.Y(p[i + 1]) - 1, 2, 2); }
    line(I, state.truth, "#1e8449", 1.5);
    line(I, state.trail, "#c0392b", 1);
    if (h.truth) {
      ctx.strokeStyle = "#1e8449"; ctx.lineWidth = 2; ctx.beginPath();
      ctx.arc(I.X(h.truth[0]), I.Y(h.truth[1]), 5, 0, 2 * Math.PI); ctx.stroke();
    }
    ctx.fillStyle = "#c0392b"; ctx.fillRect(I.X(cx) - 2, I.Y(cy) - 2, 4, 4);
    ellipse(I, h, 1);
    ctx.restore();
    ctx.fillStyle = "#333"; ctx.font = "11px sans-serif";
    const half = ZOOM * 500;
    ctx.fillText("±" + (half < 1 ? half.toFixed(1) : half.toFixed(0)) + " mm about the estimate", x0 + 4, y0 + size - 6);
    ctx = main;
  }

  function line(T, pts, color, width) {
    if (pts.length < 2) { return; }
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.beginPath();
    ctx.moveTo(T.X(pts[0][0]), T.Y(pts[0][1]));
    for (const [x, y] of pts) { ctx.lineTo(T.X(x), T.Y(y)); }
    ctx.stroke();
  }

  function robot(T, pose, color) {
    const r = state.scene.robot; if (!r) { return; }
    const [x, y, th] = pose, c = Math.cos(th), s = Math.sin(th);
    const at = ([bx, by]) => [T.X(x + c * bx - s * by), T.Y(y + s * bx + c * by)];
    ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.beginPath();
    r.footprint.forEach((q, i) => { const [u, v] = at(q); if (i) { ctx.lineTo(u, v); } else { ctx.moveTo(u, v); } });
    ctx.closePath(); ctx.stroke();
    ctx.fillStyle = color;
    for (const w of r.wheels) { const [u, v] = at(w); ctx.beginPath(); ctx.arc(u, v, 3, 0, 2 * Math.PI); ctx.fill(); }
    const reach = Math.max(...r.wheels.map(([a, b]) => Math.hypot(a, b)));
    ctx.beginPath(); ctx.moveTo(T.X(x), T.Y(y)); ctx.lineTo(T.X(x + c * reach), T.Y(y + s * reach)); ctx.stroke();
  }

  function ellipse(T, h, least = 3) {
    const [a, b, d] = h.cov; if (a === null || b === null || d === null) { return; }
    const tr = a + d, det = a * d - b * b, disc = Math.sqrt(Math.max(tr * tr / 4 - det, 0));
    const l1 = tr / 2 + disc, l2 = Math.max(tr / 2 - disc, 0), ang = 0.5 * Math.atan2(2 * b, a - d);
    const r1 = Math.max(2 * Math.sqrt(l1) * T.s, least), r2 = Math.max(2 * Math.sqrt(l2) * T.s, least);
    ctx.strokeStyle = "#c0392b"; ctx.lineWidth = 1.5; ctx.beginPath();
    ctx.ellipse(T.X(h.pose[0]), T.Y(h.pose[1]), r1, r2, -ang, 0, 2 * Math.PI); ctx.stroke();
  }

  function send(cmd) { if (state.ws && state.ws.readyState === 1) { state.ws.send(JSON.stringify(cmd)); } }
  $("pause").onclick = () => {  // says what it did at once: a paused replay sends no frame to say so
    send({ cmd: state.paused ? "play" : "pause" });
    state.clicked = performance.now(); state.paused = !state.paused; $("pause").textContent = state.paused ? "play" : "pause";
  };
  $("seek").oninput = () => { state.seeking = true; };
  $("seek").onchange = () => { state.seeking = false; send({ cmd: "seek", t: Number($("seek").value) }); };
  window.addEventListener("resize", draw);
  connect();
})();
