// The pattern page: shows /pattern.png with one image pixel on one device pixel.
//
// How: the image is placed at the viewport's top-left corner (always on a device-pixel
// edge) and given a CSS size of png size / devicePixelRatio, so that it covers exactly
// png-size device pixels.  Where the browser reports it (ResizeObserver's
// device-pixel-content-box, Chromium and Firefox), the page then checks the device-pixel
// size the browser really gave the image and the viewport, instead of trusting the
// arithmetic: with a fractional devicePixelRatio (browser zoom, many Android phones)
// CSS sizes are rounded to layout units and the product need not be an integer.  If the
// check fails once, the CSS size is corrected by the measured ratio and checked again.
// A fractional ratio that the browser can not measure is reported as "not verified"
// rather than assumed exact.  image-rendering: pixelated keeps the pixels sharp even then.
(() => {
  'use strict';
  const root = document.documentElement;
  const img = document.getElementById('pattern');
  const vp = document.getElementById('viewport');
  const extent = document.getElementById('extent');
  const hint = document.getElementById('hint');
  const notice = document.getElementById('notice');

  const HINT_S = 3;
  // Everything the page decided, for people (the notice) and for tests (window.spiralposDisplay).
  const state = {
    state: 'loading', pattern_px: null, viewport_device_px: null, viewport_css_px: null,
    image_device_px: null, dpr: null, measured: false, one_to_one: false, fits: false,
    fullscreen: false, wake_lock: 'not requested', reason: '',
  };
  window.spiralposDisplay = state;

  let vpBox = null;      // [w, h] device px of the viewport, as the browser reports it
  let imgBox = null;     // [w, h] device px of the image, as the browser reports it
  let correction = [1, 1];
  let corrections = 0;
  let noticeDismissedFor = '';

  function devicePixels(entry) {
    const d = entry.devicePixelContentBoxSize && entry.devicePixelContentBoxSize[0];
    return d ? [Math.round(d.inlineSize), Math.round(d.blockSize)] : null;
  }

  let observer = null;
  if ('ResizeObserver' in window) {
    observer = new ResizeObserver((entries) => {
      for (const e of entries) {
        if (e.target === vp) vpBox = devicePixels(e);
        if (e.target === img) imgBox = devicePixels(e);
      }
      evaluate();
    });
    for (const el of [vp, img]) {
      try { observer.observe(el, { box: 'device-pixel-content-box' }); }
      catch (err) { observer.observe(el); }   // browsers without that box option
    }
  }

  // Enough digits that W x DPR comes out a whole number again (spiralpos pattern checks it).
  // devicePixelRatio, with float noise around whole numbers removed (emulation gives 1.00000003).
  function ratio() {
    const d = window.devicePixelRatio || 1;
    return Math.abs(d - Math.round(d)) < 1e-6 ? Math.round(d) : d;
  }
  function fmt(v) { return Number.isInteger(v) ? String(v) : String(+v.toFixed(9)); }
  function isFullscreen() {
    return !!(document.fullscreenElement || document.webkitFullscreenElement);
  }

  function size() {
    if (!img.naturalWidth) return;
    const dpr = ratio();
    const w = img.naturalWidth, h = img.naturalHeight;
    img.style.width = (w / dpr) * correction[0] + 'px';
    img.style.height = (h / dpr) * correction[1] + 'px';
    extent.style.width = img.style.width;
    extent.style.height = img.style.height;
  }

  // A device-pixel box is trusted only where it agrees with CSS size x devicePixelRatio to
  // within rounding: under DevTools device emulation (Playwright's device_scale_factor)
  // Chromium reports CSS pixels there, which must not be mistaken for a mismatch.
  function plausible(box, cssW, cssH, dpr) {
    return !!box && Math.abs(box[0] - cssW * dpr) <= 1.5 && Math.abs(box[1] - cssH * dpr) <= 1.5;
  }

  function evaluate() {
    if (!img.naturalWidth) return;
    const dpr = ratio();
    const w = img.naturalWidth, h = img.naturalHeight;
    const vr = vp.getBoundingClientRect();
    const cssW = parseFloat(img.style.width), cssH = parseFloat(img.style.height);
    const vpOk = plausible(vpBox, vr.width, vr.height, dpr);
    const imgOk = plausible(imgBox, cssW, cssH, dpr);
    const measured = vpOk && imgOk;
    const vpDev = vpOk ? vpBox : [Math.round(vr.width * dpr), Math.round(vr.height * dpr)];
    const imgDev = imgOk ? imgBox : [Math.round(cssW * dpr), Math.round(cssH * dpr)];
    if (imgOk && (imgBox[0] !== w || imgBox[1] !== h) && corrections < 2) {
      // The browser rounded the CSS size to another device size: correct it (once or twice).
      corrections += 1;
      correction = [correction[0] * w / imgBox[0], correction[1] * h / imgBox[1]];
      size();
      return;   // the observer calls again with the new box
    }
    const sameSize = imgDev[0] === w && imgDev[1] === h;
    const oneToOne = sameSize && (measured || Number.isInteger(dpr));
    const fits = vpDev[0] === w && vpDev[1] === h;
    Object.assign(state, {
      pattern_px: [w, h], viewport_device_px: vpDev,
      viewport_css_px: [window.innerWidth, window.innerHeight], image_device_px: imgDev,
      dpr: dpr, measured: measured, one_to_one: oneToOne, fits: fits, fullscreen: isFullscreen(),
    });
    let s, reason;
    if (!oneToOne) {
      s = sameSize ? 'unverified' : 'scaled';
      reason = sameSize
        ? `devicePixelRatio ${fmt(dpr)} is fractional and this browser does not report device pixels`
        : `the browser drew the ${w} x ${h} pattern on ${imgDev[0]} x ${imgDev[1]} device pixels`;
    } else if (!fits) {
      s = 'mismatch';
      reason = `the screen has ${vpDev[0]} x ${vpDev[1]} device pixels, the pattern ${w} x ${h}`;
    } else {
      s = 'exact';
      reason = 'one image pixel on one device pixel, filling the screen';
    }
    state.state = s;
    state.reason = reason;
    root.dataset.state = s;
    extent.hidden = s === 'exact';
    render();
  }

  function el(tag, text, attrs) {
    const e = document.createElement(tag);
    if (text !== undefined) e.textContent = text;
    if (attrs) for (const k in attrs) e.setAttribute(k, attrs[k]);
    return e;
  }

  function para(child) { const p = el('p'); p.append(child); return p; }

  function render() {
    const s = state;
    hintText();
    if (s.state === 'exact' || noticeDismissedFor === key()) { notice.hidden = true; return; }
    notice.replaceChildren();
    const title = {
      mismatch: 'The pattern does not match this screen',
      scaled: 'The pattern is not shown one pixel per pixel',
      unverified: 'One pattern pixel per screen pixel can not be verified',
    }[s.state];
    notice.append(el('h1', title));
    notice.append(el('p', s.reason + '.'));
    const t = el('table');
    const row = (k, v) => { const r = el('tr'); r.append(el('th', k), el('td', v)); t.append(r); };
    row('pattern.png', `${s.pattern_px[0]} x ${s.pattern_px[1]} px`);
    row('this screen', `${s.viewport_device_px[0]} x ${s.viewport_device_px[1]} device px` +
        ` (${s.viewport_css_px[0]} x ${s.viewport_css_px[1]} CSS px at devicePixelRatio ${fmt(s.dpr)})`);
    row('pattern drawn on', `${s.image_device_px[0]} x ${s.image_device_px[1]} device px` +
        (s.measured ? ' (measured by the browser)' : ' (computed)'));
    notice.append(t);
    if (s.state === 'mismatch') {
      notice.append(el('p', 'The pattern is drawn one pixel per device pixel from the top-left ' +
        'corner (its edge is the dashed red line), but the locator assumes it fills the screen ' +
        'exactly: positions would be wrong.'));
      if (!s.fullscreen) {
        notice.append(el('p', 'Tap for full screen first: the browser\u2019s bars take up room.'));
      }
      const cw = s.viewport_device_px[0] / s.dpr, ch = s.viewport_device_px[1] / s.dpr;
      const p = el('p', 'To render a pattern for this screen (PPI = its pixels per inch):');
      notice.append(p);
      notice.append(para(el('code',
        `spiralpos pattern --for-screen ${fmt(cw)} ${fmt(ch)} ${fmt(s.dpr)} --ppi PPI --out DIR`)));
      notice.append(para(el('code', 'spiralpos display --pattern DIR')));
    } else {
      notice.append(el('p', 'Set the browser zoom to 100 % (and turn off display scaling), ' +
        'or use a browser that reports device pixels (Chromium, Firefox).'));
    }
    const b = el('button', 'hide this notice', { type: 'button' });
    b.addEventListener('click', (ev) => { ev.stopPropagation(); noticeDismissedFor = key(); render(); });
    notice.append(para(b));
    notice.hidden = false;
  }

  function key() {
    const s = state;
    return [s.state, s.viewport_device_px, s.image_device_px, s.dpr].join('|');
  }

  function hintText() {
    const s = state;
    if (!s.pattern_px) { hint.textContent = 'loading the pattern\u2026'; return; }
    const fs = fullscreenSupported() ? (s.fullscreen ? 'full screen' : 'tap for full screen')
      : 'full screen: not offered by this browser (on a phone: add the page to the home screen)';
    hint.textContent = `${fs} \u00b7 pattern ${s.pattern_px[0]} x ${s.pattern_px[1]} \u00b7 ` +
      `screen ${s.viewport_device_px[0]} x ${s.viewport_device_px[1]} device px \u00b7 ` +
      `keep awake: ${s.wake_lock}`;
  }

  let hintTimer = null;
  function showHint() {
    hint.classList.remove('gone');
    clearTimeout(hintTimer);
    hintTimer = setTimeout(() => hint.classList.add('gone'), HINT_S * 1000);
  }

  function fullscreenSupported() {
    return !!(root.requestFullscreen || root.webkitRequestFullscreen);
  }
  function enterFullscreen() {
    if (isFullscreen()) return;
    try {
      const p = root.requestFullscreen ? root.requestFullscreen({ navigationUI: 'hide' })
        : root.webkitRequestFullscreen && root.webkitRequestFullscreen();
      if (p && p.catch) p.catch(() => {});
    } catch (err) { /* refused: the hint says how to get full screen otherwise */ }
  }

  // Keep the screen awake: the Screen Wake Lock API needs a secure context (https or
  // localhost); over plain http on the LAN the hint says it is unavailable.
  let wakeLock = null;
  async function keepAwake() {
    if (!('wakeLock' in navigator)) {
      state.wake_lock = window.isSecureContext ? 'not offered by this browser'
        : 'unavailable over plain http (needs https or localhost): turn auto-lock off';
      hintText();
      return;
    }
    if (wakeLock && !wakeLock.released) return;
    try {
      wakeLock = await navigator.wakeLock.request('screen');
      state.wake_lock = 'on';
      wakeLock.addEventListener('release', () => { state.wake_lock = 'released'; hintText(); });
    } catch (err) {
      state.wake_lock = `refused (${err.name})`;
    }
    hintText();
  }

  function relayout() { corrections = 0; correction = [1, 1]; size(); evaluate(); }

  img.addEventListener('load', () => { relayout(); showHint(); });
  if (img.complete && img.naturalWidth) { relayout(); showHint(); }
  window.addEventListener('resize', relayout);
  for (const ev of ['fullscreenchange', 'webkitfullscreenchange']) {
    document.addEventListener(ev, () => { relayout(); showHint(); });
  }
  // A change of devicePixelRatio (browser zoom, moving the window to another monitor).
  function watchDpr() {
    const mq = window.matchMedia(`(resolution: ${window.devicePixelRatio}dppx)`);
    mq.addEventListener('change', () => { relayout(); watchDpr(); }, { once: true });
  }
  if (window.matchMedia) watchDpr();
  document.addEventListener('click', () => { enterFullscreen(); keepAwake(); showHint(); });
  document.addEventListener('keydown', (ev) => {
    if (ev.key === 'f') enterFullscreen();
    if (ev.key === 'i') showHint();
    if (ev.key === 'Escape') { clearTimeout(hintTimer); hint.classList.add('gone'); }
  });
  document.addEventListener('visibilitychange', () => {
    if (document.visibilityState === 'visible') keepAwake();
  });
  document.addEventListener('contextmenu', (ev) => ev.preventDefault());
  keepAwake();
})();
