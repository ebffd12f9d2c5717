// holostream hologram viewer: one view per horizontal position, as an eye walking past.
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("viewer-data").textContent);
  const views = data.views;            // [{view: store view number, src: image path, angle}]
  const n = views.length;
  const layoutEl = document.getElementById("layout");
  const figure = document.getElementById("stage-wrap");
  const stage = document.getElementById("stage");
  const img = document.getElementById("view");
  const slider = document.getElementById("view-slider");
  const label = document.getElementById("view-label");
  const WIDE = window.matchMedia("(min-width: 900px)");
  let current = -1;

  // The image keeps its aspect from the start (no jump when the first view arrives).
  img.width = data.width;
  img.height = data.height;

  // Preload every view so moving across the image never waits for the disk.
  const cache = views.map(function (v) { const im = new Image(); im.src = v.src; return im; });

  function labelText(k) {
    const v = views[k];
    return "view " + v.view + " (" + (k + 1) + " of " + n + ")" +
      (v.angle ? " \u00b7 " + v.angle : "");
  }

  function show(k) {
    k = Math.max(0, Math.min(n - 1, k | 0));
    if (k === current) return;
    current = k;
    img.src = views[k].src;
    img.alt = "view " + views[k].view;
    img.dataset.view = String(views[k].view);
    img.dataset.index = String(k);
    document.body.dataset.view = String(views[k].view);
    slider.value = String(k);
    label.textContent = labelText(k);
  }

  function indexAt(clientX) {
    const r = stage.getBoundingClientRect();
    const f = r.width > 0 ? (clientX - r.left) / r.width : 0.5;
    return Math.floor(Math.max(0, Math.min(0.999999, f)) * n);
  }

  // The label keeps the width of its longest text, so the slider never changes width.
  function fixLabelWidth() {
    const probe = document.createElement("span");
    probe.style.cssText = "position:absolute;visibility:hidden;white-space:nowrap";
    label.appendChild(probe);
    let widest = 0;
    for (let k = 0; k < n; k++) {
      probe.textContent = labelText(k);
      widest = Math.max(widest, probe.getBoundingClientRect().width);
    }
    label.removeChild(probe);
    label.style.width = Math.ceil(widest + 1) + "px";
  }

  // The image as wide as its column allows (smooth scaling, aspect kept), but never
  // taller than the window leaves below the header, so the whole view is in sight.
  function layout() {
    const aspect = data.width / data.height;
    const style = getComputedStyle(layoutEl);
    const gap = parseFloat(style.columnGap) || 0;
    const mainW = layoutEl.clientWidth;
    const top = layoutEl.getBoundingClientRect().top + window.scrollY;
    const panel = Math.min(460, Math.max(300, 0.36 * mainW));  // kept beside the image
    let w = 0;
    for (let pass = 0; pass < 2; pass++) {  // the caption's height depends on the width
      const below = figure.offsetHeight - stage.offsetHeight + 24;
      const capH = Math.max(160, window.innerHeight - top - below);
      w = WIDE.matches ? mainW - gap - panel : mainW;
      w = Math.max(64, Math.floor(Math.min(w, capH * aspect)));
      figure.classList.toggle("narrow", w < 440);
    }
    layoutEl.style.setProperty("--stage-w", w + "px");
    const shown = stage.getBoundingClientRect().width;
    img.dataset.scale = String(shown / data.width);
  }

  stage.addEventListener("pointermove", function (e) { show(indexAt(e.clientX)); });
  stage.addEventListener("pointerdown", function (e) {
    if (e.pointerType === "mouse" && stage.setPointerCapture) {
      try { stage.setPointerCapture(e.pointerId); } catch (_) { /* not capturable */ }
    }
    stage.focus({ preventScroll: true });
    show(indexAt(e.clientX));
  });
  document.addEventListener("keydown", function (e) {
    if (e.target === slider || e.altKey || e.ctrlKey || e.metaKey) return;
    const step = { ArrowLeft: -1, ArrowRight: 1 }[e.key];
    if (step) { show(current + step); e.preventDefault(); }
    else if (e.key === "Home") { show(0); e.preventDefault(); }
    else if (e.key === "End") { show(n - 1); e.preventDefault(); }
  });
  slider.max = String(n - 1);
  slider.addEventListener("input", function () { show(Number(slider.value)); });
  window.addEventListener("resize", layout);

  // The summary and the folded provenance: text only, never HTML from the store.
  document.getElementById("subtitle").textContent = data.subtitle || "";
  const summary = document.getElementById("summary");
  (data.summary || []).forEach(function (row) {
    const dt = document.createElement("dt");
    const dd = document.createElement("dd");
    dt.textContent = row[0];
    dd.textContent = row[1];
    summary.appendChild(dt);
    summary.appendChild(dd);
  });
  const body = document.getElementById("provenance-body");
  (data.provenance || []).forEach(function (section) {
    const h = document.createElement("h3");
    h.textContent = section.title;
    const pre = document.createElement("pre");
    pre.textContent = section.text;
    body.appendChild(h);
    body.appendChild(pre);
  });

  show(Math.floor((n - 1) / 2));
  fixLabelWidth();
  layout();
  document.body.dataset.ready = cache.length ? "yes" : "no";
})();
