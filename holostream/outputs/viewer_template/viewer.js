// holostream hologram viewer: one view per horizontal position, as an eye walking past.
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("viewer-data").textContent);
  const views = data.views;            // [{view: store view number, src: image path}]
  const n = views.length;
  const stage = document.getElementById("stage");
  const img = document.getElementById("view");
  const slider = document.getElementById("view-slider");
  const label = document.getElementById("view-label");
  const info = document.getElementById("info");
  let current = -1;

  // Preload every view so moving across the image never waits for the disk.
  const cache = views.map(function (v) { const im = new Image(); im.src = v.src; return im; });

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
    label.textContent = "view " + views[k].view + " (" + (k + 1) + " of " + n + ")";
  }

  function indexAt(clientX) {
    const r = stage.getBoundingClientRect();
    const f = r.width > 0 ? (clientX - r.left) / r.width : 0.5;
    return Math.floor(Math.max(0, Math.min(0.999999, f)) * n);
  }

  // Integer zoom (crisp pixels) to fill the space beside the panel; shrink if too large.
  function layout() {
    const wide = window.innerWidth >= 760;
    const avail = Math.max(64, window.innerWidth - 32 - (wide ? 360 : 0));
    const availH = Math.max(64, window.innerHeight - 140);
    let zoom = Math.min(avail / data.width, availH / data.height);
    zoom = zoom >= 1 ? Math.min(8, Math.floor(zoom)) : zoom;
    img.style.width = Math.round(data.width * zoom) + "px";
    img.style.height = Math.round(data.height * zoom) + "px";
    img.classList.toggle("smooth", zoom < 1);
    img.dataset.zoom = String(zoom);
  }

  stage.addEventListener("pointermove", function (e) { show(indexAt(e.clientX)); });
  stage.addEventListener("pointerdown", function (e) {
    if (stage.setPointerCapture) { try { stage.setPointerCapture(e.pointerId); } catch (_) {} }
    stage.focus({ preventScroll: true });
    show(indexAt(e.clientX));
  });
  document.addEventListener("keydown", function (e) {
    if (e.target === slider) return;   // the slider handles its own keys
    const step = { ArrowLeft: -1, ArrowRight: 1 }[e.key];
    if (step) { show(current + step); e.preventDefault(); }
    else if (e.key === "Home") { show(0); e.preventDefault(); }
    else if (e.key === "End") { show(n - 1); e.preventDefault(); }
  });
  slider.max = String(n - 1);
  slider.addEventListener("input", function () { show(Number(slider.value)); });
  window.addEventListener("resize", layout);

  // The information panel: text only, never HTML from the store.
  (data.info || []).forEach(function (section) {
    const h = document.createElement("h2");
    h.textContent = section.title;
    const dl = document.createElement("dl");
    (section.rows || []).forEach(function (row) {
      const dt = document.createElement("dt");
      const dd = document.createElement("dd");
      dt.textContent = row[0];
      dd.textContent = row[1];
      dl.appendChild(dt);
      dl.appendChild(dd);
    });
    info.appendChild(h);
    info.appendChild(dl);
  });

  layout();
  show(Math.floor((n - 1) / 2));
  document.body.dataset.ready = cache.length ? "yes" : "no";
})();
