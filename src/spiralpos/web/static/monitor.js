// The monitor page: live frame with overlay, fix figures, stage status, trace, goto form.
// Updates arrive as server-sent events (/api/events), one per locator step; the frame of
// an update is fetched from /api/frame (skipped while the previous one is still loading,
// so a slow link shows fewer frames but never falls behind).
(() => {
  'use strict';
  const $ = (id) => document.getElementById(id);
  const TRACE_S = 60;
  const COLOURS = { arm: '#ff3b30', marker: '#ffcc00', lattice: '#34c759', used: '#00aaff',
    centre: '#ff2dff' };
  const layers = {};
  const trace = [];           // {t, x, y, tx, ty}
  const overlays = new Map(); // seq -> overlay, to draw each frame with its own overlay
  let frame = null;           // {bitmap, seq}
  let frameBusy = false;
  let latest = null;
  const arrivals = [];
  const monitor = { seq: 0, updates: 0, x_mm: null, y_mm: null };
  window.spiralposMonitor = monitor;    // for tests

  for (const cb of document.querySelectorAll('#layers input')) {
    layers[cb.dataset.role] = cb.checked;
    cb.addEventListener('change', () => { layers[cb.dataset.role] = cb.checked; drawFrame(); });
  }

  // --- number formats: mm with micrometre resolution, sigma in micrometres ---
  // two significant digits for a standard deviation, however small (0.0046 um, 1.2 um)
  const sig = (v) => Math.abs(v) >= 10 ? v.toFixed(1) : v.toPrecision(2);
  const fin = (v) => typeof v === 'number' && Number.isFinite(v);
  const mm = (v) => fin(v) ? v.toFixed(4) + ' mm' : '\u2013';
  const um = (v) => fin(v) ? '\u00b1 ' + sig(v * 1000) + ' \u00b5m' : '';
  const deg = (v) => fin(v) ? (v * 180 / Math.PI).toFixed(4) + '\u00b0' : '\u2013';
  const mdeg = (v) => fin(v) ? '\u00b1 ' + sig(v * 180 / Math.PI * 1000) + ' m\u00b0' : '';

  function badge(el, text, kind) { el.textContent = text; el.className = 'badge ' + (kind || ''); }

  function applyUpdate(u, inTrace) {
    latest = u;
    monitor.seq = u.seq; monitor.updates += 1;
    const now = performance.now();
    arrivals.push(now);
    while (arrivals.length && now - arrivals[0] > 3000) arrivals.shift();
    if (arrivals.length > 1) {
      $('rate').textContent = ((arrivals.length - 1) / ((now - arrivals[0]) / 1000)).toFixed(1) + ' updates/s';
    }
    const f = u.fix;
    if (f) {
      badge($('fix-status'), f.success ? f.status : (f.status || 'failed'), f.success ? 'ok' : 'bad');
      $('fix-x').textContent = mm(f.x_mm); $('fix-sx').textContent = um(f.sigma_x_mm);
      $('fix-y').textContent = mm(f.y_mm); $('fix-sy').textContent = um(f.sigma_y_mm);
      $('fix-theta').textContent = deg(f.theta_rad); $('fix-st').textContent = mdeg(f.sigma_theta_rad);
      $('fix-message').textContent = (f.message || '') +
        (fin(f.elapsed_s) ? ` (locator ${(f.elapsed_s * 1000).toFixed(0)} ms)` : '');
      monitor.x_mm = f.x_mm; monitor.y_mm = f.y_mm;
    } else {
      badge($('fix-status'), 'no fix', 'warn');
    }
    const tr = u.truth;
    $('truth').hidden = !tr;
    if (tr && f && fin(f.x_mm) && fin(tr.x_mm)) {
      $('err-x').textContent = ((f.x_mm - tr.x_mm) * 1000).toFixed(3) + ' \u00b5m';
      $('err-y').textContent = ((f.y_mm - tr.y_mm) * 1000).toFixed(3) + ' \u00b5m';
    }
    renderStages(u.stages || []);
    renderDetails(u.details || {});
    if (f && f.success && fin(f.x_mm) && !inTrace) {
      trace.push({ t: u.t_s, x: f.x_mm, y: f.y_mm, tx: tr ? tr.x_mm : null, ty: tr ? tr.y_mm : null });
      while (trace.length && trace[trace.length - 1].t - trace[0].t > TRACE_S) trace.shift();
    }
    document.body.dataset.seq = String(u.seq);
    if (u.overlay) {
      // offer a layer switch only for what this overlay has
      const roles = new Set((u.overlay.items || []).map((it) => it.role));
      for (const cb of document.querySelectorAll('#layers input')) {
        cb.parentElement.hidden = !roles.has(cb.dataset.role);
      }
      overlays.set(u.seq, u.overlay);
      for (const k of overlays.keys()) { if (k < u.seq - 30) overlays.delete(k); }
    }
    if (u.frame) {
      $('frame-info').textContent = `${u.frame.width_px} x ${u.frame.height_px} px, #${u.seq}`;
      fetchFrame(u.frame.url);
    }
    drawTrace();
  }

  function renderStages(stages) {
    const body = document.querySelector('#stages tbody');
    body.replaceChildren();
    for (const s of stages) {
      const head = document.createElement('tr');
      const th = document.createElement('th');
      th.colSpan = 4; th.className = 'muted';
      th.textContent = s.name + (s.simulated ? ' (simulated)' : ' (hardware)');
      head.append(th); body.append(head);
      for (const a of s.axes) {
        const tr = document.createElement('tr');
        const cells = [a.name, mm(a.position_mm),
          a.target_mm == null ? '' : mm(a.target_mm),
          a.fault ? a.fault : (a.moving ? 'moving' : 'idle') + (a.homed === false ? ', not homed' : '')];
        cells.forEach((c, i) => {
          const td = document.createElement('td'); td.textContent = c;
          if (i === 3 && a.fault) td.className = 'fault';
          tr.append(td);
        });
        tr.dataset.axis = a.name;
        body.append(tr);
      }
    }
  }

  function renderDetails(d) {
    const body = document.querySelector('#details tbody');
    body.replaceChildren();
    for (const [k, v] of Object.entries(d)) {
      const tr = document.createElement('tr');
      const th = document.createElement('th'); th.textContent = k;
      const td = document.createElement('td');
      td.textContent = typeof v === 'number' ? (Number.isInteger(v) ? String(v) : v.toPrecision(4))
        : Array.isArray(v) ? v.join(', ') : v === null ? '\u2013' : String(v);
      tr.append(th, td); body.append(tr);
    }
    $('details-box').hidden = Object.keys(d).length === 0;
  }

  async function fetchFrame(url) {
    if (frameBusy) return;
    frameBusy = true;
    try {
      const r = await fetch(url, { cache: 'no-store' });
      if (!r.ok) return;
      const seq = parseInt(r.headers.get('x-frame-seq') || '0', 10);
      const bitmap = await createImageBitmap(await r.blob());
      if (frame && frame.bitmap.close) frame.bitmap.close();
      frame = { bitmap, seq };
      drawFrame();
    } catch (err) { /* the next update tries again */ }
    finally { frameBusy = false; }
  }

  function drawFrame() {
    const c = $('frame');
    if (!frame) return;
    const bw = frame.bitmap.width, bh = frame.bitmap.height;
    const cssW = c.clientWidth || 640;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(cssW * dpr), h = Math.round(cssW * bh / bw * dpr);
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    const g = c.getContext('2d');
    g.imageSmoothingEnabled = true;
    g.drawImage(frame.bitmap, 0, 0, w, h);
    const ov = overlays.get(frame.seq);
    if (!ov || !ov.frame_px) return;
    const k = w / ov.frame_px[0];
    g.save();
    g.scale(k, k);
    const lw = 1.5 * dpr / k;
    for (const it of ov.items || []) {
      if (layers[it.role] === false) continue;
      g.strokeStyle = g.fillStyle = COLOURS[it.role] || '#f0f';
      g.lineWidth = lw;
      if (it.type === 'polyline' && it.points.length > 1) {
        g.beginPath(); g.moveTo(it.points[0][0], it.points[0][1]);
        for (const p of it.points) g.lineTo(p[0], p[1]);
        g.stroke();
      } else if (it.type === 'circle') {
        g.beginPath(); g.arc(it.centre[0], it.centre[1], it.radius_px, 0, 2 * Math.PI); g.stroke();
      } else if (it.type === 'points') {
        const r = 2 * dpr / k;
        for (const p of it.points) g.fillRect(p[0] - r / 2, p[1] - r / 2, r, r);
      } else if (it.type === 'cross') {
        const r = 12 * dpr / k;
        g.beginPath();
        g.moveTo(it.centre[0] - r, it.centre[1]); g.lineTo(it.centre[0] + r, it.centre[1]);
        g.moveTo(it.centre[0], it.centre[1] - r); g.lineTo(it.centre[0], it.centre[1] + r);
        g.stroke();
      } else if (it.type === 'lattice') {
        const n = it.cells, o = it.origin, a = it.a, b = it.b;
        g.beginPath();
        for (let i = -n; i <= n + 1; i++) {
          g.moveTo(o[0] + i * a[0] - n * b[0], o[1] + i * a[1] - n * b[1]);
          g.lineTo(o[0] + i * a[0] + (n + 1) * b[0], o[1] + i * a[1] + (n + 1) * b[1]);
          g.moveTo(o[0] + i * b[0] - n * a[0], o[1] + i * b[1] - n * a[1]);
          g.lineTo(o[0] + i * b[0] + (n + 1) * a[0], o[1] + i * b[1] + (n + 1) * a[1]);
        }
        g.stroke();
      }
    }
    g.restore();
  }

  // --- trace: x(t) above, y(t) below, plain canvas ---
  function drawTrace() {
    const c = $('trace');
    const dpr = window.devicePixelRatio || 1;
    const cssW = c.clientWidth || 900;
    const w = Math.round(cssW * dpr), h = Math.round(300 * dpr);
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; c.style.height = '300px'; }
    const g = c.getContext('2d');
    g.clearRect(0, 0, w, h);
    g.save(); g.scale(dpr, dpr);
    const fg = getComputedStyle(document.body).color;
    const W = cssW, H = 300, left = 78, right = 10, gap = 22;
    const ph = (H - gap - 20) / 2;
    if (!trace.length) { g.restore(); return; }
    const t1 = trace[trace.length - 1].t, t0 = Math.max(trace[0].t, t1 - TRACE_S);
    const tspan = Math.max(t1 - t0, 1);
    const panels = [['x', 'tx', 0], ['y', 'ty', ph + gap]];
    g.font = '11px ui-monospace, monospace';
    for (const [key, tkey, top] of panels) {
      let lo = Infinity, hi = -Infinity;
      for (const p of trace) {
        for (const v of [p[key], p[tkey]]) { if (fin(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
      }
      if (!fin(lo)) continue;
      const mid = (lo + hi) / 2;
      const span = Math.max(hi - lo, 0.002) * 1.15;
      lo = mid - span / 2; hi = mid + span / 2;
      const X = (t) => left + (t - t0) / tspan * (W - left - right);
      const Y = (v) => top + ph - (v - lo) / (hi - lo) * ph;
      g.strokeStyle = 'rgba(128,128,128,0.35)'; g.lineWidth = 1;
      g.strokeRect(left, top, W - left - right, ph);
      g.fillStyle = fg;
      g.fillText(`${key} ${hi.toFixed(4)}`, 4, top + 10);
      g.fillText(`  ${lo.toFixed(4)}`, 4, top + ph);
      g.fillText('mm', 4, top + ph / 2 + 4);
      const line = (k, dash, colour) => {
        g.setLineDash(dash); g.strokeStyle = colour; g.lineWidth = 1.5; g.beginPath();
        let started = false;
        for (const p of trace) {
          if (p.t < t0 || !fin(p[k])) { started = false; continue; }
          if (!started) { g.moveTo(X(p.t), Y(p[k])); started = true; } else g.lineTo(X(p.t), Y(p[k]));
        }
        g.stroke(); g.setLineDash([]);
      };
      line(tkey, [5, 4], '#999');
      line(key, [], key === 'x' ? '#0a84ff' : '#ff375f');
    }
    g.fillStyle = fg;
    g.fillText(`t ${t0.toFixed(1)} .. ${t1.toFixed(1)} s`, left, H - 4);
    g.restore();
  }

  // --- control ---
  // The pairing secret of a LAN server comes in the link the server printed (#pair=...);
  // kept for this tab only, sent as a header (never in a URL the server logs).
  const PAIR_KEY = 'spiralpos-pair';
  (function takePairing() {
    const m = /(?:^#|&)pair=([A-Za-z0-9_-]+)/.exec(location.hash || '');
    if (m) {
      try { sessionStorage.setItem(PAIR_KEY, m[1]); } catch (e) { /* storage off: header below */ }
      window.__spiralposPair = m[1];
      history.replaceState(null, '', location.pathname + location.search);
    }
  })();
  function pairing() {
    try { return sessionStorage.getItem(PAIR_KEY) || window.__spiralposPair || ''; }
    catch (e) { return window.__spiralposPair || ''; }
  }

  async function post(url, body) {
    const headers = { 'content-type': 'application/json' };
    const pair = pairing();
    if (pair) headers['x-spiralpos-pair'] = pair;
    const r = await fetch(url, { method: 'POST', headers, body: JSON.stringify(body || {}) });
    const j = await r.json().catch(() => ({}));
    if (!r.ok) throw new Error(j.error || `HTTP ${r.status}`);
    return j;
  }

  function setupControl(cfg) {
    const ctl = cfg.control || {};
    if (!ctl.enabled) {
      $('control-off').hidden = !cfg.monitor;
      $('control-off').textContent = 'Control: ' + (ctl.reason || 'off');
      return;
    }
    if (ctl.pairing && !pairing()) {
      $('control-off').hidden = false;
      $('control-off').textContent = 'Control: open the monitor link the server printed ' +
        '(it carries the pairing secret) to move the stage from this device';
      return;
    }
    const form = $('goto');
    form.hidden = false;
    const lim = (cfg.monitor && cfg.monitor.limits_mm) || {};
    for (const a of ['x', 'y']) {
      const inp = $('goto-' + a);
      if (lim[a]) { inp.min = lim[a][0]; inp.max = lim[a][1]; inp.title = `${lim[a][0]} .. ${lim[a][1]} mm`; }
    }
    form.addEventListener('submit', async (ev) => {
      ev.preventDefault();
      const x = parseFloat($('goto-x').value), y = parseFloat($('goto-y').value);
      try {
        // a new target from this form replaces a move under way, and the answer says so
        const j = await post('/api/goto', { x_mm: x, y_mm: y, replace: true });
        const sup = j.superseded ? ` (replaces the move to (${j.superseded[0]}, ${j.superseded[1]}) mm)` : '';
        $('goto-result').textContent = `going to (${x}, ${y}) mm${sup}`;
      } catch (err) { $('goto-result').textContent = 'refused: ' + err.message; }
    });
    $('halt').addEventListener('click', async () => {
      try { await post('/api/halt'); $('goto-result').textContent = 'stopped'; }
      catch (err) { $('goto-result').textContent = 'refused: ' + err.message; }
    });
  }

  function failure(text) { $('failure').hidden = !text; $('failure').textContent = text || ''; }

  async function start() {
    let cfg;
    try { cfg = await (await fetch('/api/config')).json(); }
    catch (err) { failure('cannot reach the server'); return; }
    if (!cfg.monitor) {
      $('source-name').textContent = 'no live source';
      failure('This server shows the pattern only (spiralpos display --monitor none).');
      return;
    }
    $('source-name').textContent = cfg.monitor.name +
      (fin(cfg.monitor.rate_hz) ? ` \u00b7 nominal ${cfg.monitor.rate_hz} Hz` : '');
    setupControl(cfg);
    try {
      const st = await (await fetch('/api/state')).json();
      for (const p of st.trace || []) {
        trace.push({ t: p.t_s, x: p.x_mm, y: p.y_mm, tx: p.true_x_mm, ty: p.true_y_mm });
      }
      if (st.update) applyUpdate(st.update, true);   // already the trace's last point
      if (st.error) failure('source stopped: ' + st.error);
    } catch (err) { /* events will bring the state */ }
    const es = new EventSource('/api/events');
    es.addEventListener('open', () => badge($('link'), 'live', 'ok'));
    es.addEventListener('error', () => badge($('link'), 'reconnecting', 'warn'));
    es.addEventListener('update', (ev) => {
      const u = JSON.parse(ev.data);
      if (!latest || u.seq > latest.seq) applyUpdate(u);
    });
    es.addEventListener('failure', (ev) => failure('source stopped: ' + JSON.parse(ev.data).error));
  }
  window.addEventListener('resize', () => { drawFrame(); drawTrace(); });
  start();
})();
