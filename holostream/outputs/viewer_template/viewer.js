// holostream hologram viewer: one view per horizontal position, as an eye walking past;
// a view grid (data.grid = [rows, columns], views row-major from the top-left eye
// position) is walked in two dimensions: x picks the column, y the row.
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("viewer-data").textContent);
  const views = data.views;            // [{view: store view number, src: image path, angle}]
  const n = views.length;
  const grid = data.grid || null;      // only for a grid of more than one row
  const rows = grid ? grid[0] : 1;
  const cols = grid ? grid[1] : n;
  const noun = data.noun || "view";
  const layoutEl = document.getElementById("layout");
  const figure = document.getElementById("stage-wrap");
  const stage = document.getElementById("stage");
  const img = document.getElementById("view");
  const slider = document.getElementById("view-slider");
  const rowSlider = document.getElementById("row-slider");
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
    if (grid) {
      return noun + " " + v.view + " \u00b7 row " + Math.floor(k / cols) + ", column " +
        (k % cols) + " of " + rows + " \u00d7 " + cols;
    }
    return "view " + v.view + " (" + (k + 1) + " of " + n + ")" +
      (v.angle ? " \u00b7 " + v.angle : "");
  }

  // A grid's summary also says which (row, column) is shown.
  let position = null;

  function show(k) {
    k = Math.max(0, Math.min(n - 1, k | 0));
    if (k === current) return;
    current = k;
    img.src = views[k].src;
    img.alt = "view " + views[k].view;
    img.dataset.view = String(views[k].view);
    img.dataset.index = String(k);
    document.body.dataset.view = String(views[k].view);
    if (grid) {
      const r = Math.floor(k / cols), c = k % cols;
      img.dataset.row = String(r);
      img.dataset.column = String(c);
      slider.value = String(c);
      rowSlider.value = String(r);
      if (position) position.textContent = "row " + r + ", column " + c;
    } else {
      slider.value = String(k);
    }
    label.textContent = labelText(k);
  }

  function showAt(r, c) {
    r = Math.max(0, Math.min(rows - 1, r | 0));
    c = Math.max(0, Math.min(cols - 1, c | 0));
    show(r * cols + c);
  }

  function cell(f, count) {
    return Math.floor(Math.max(0, Math.min(0.999999, f)) * count);
  }

  function indexAt(clientX, clientY) {
    const r = stage.getBoundingClientRect();
    const fx = r.width > 0 ? (clientX - r.left) / r.width : 0.5;
    if (!grid) return cell(fx, n);
    const fy = r.height > 0 ? (clientY - r.top) / r.height : 0.5;
    return cell(fy, rows) * cols + cell(fx, cols);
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

  stage.addEventListener("pointermove", function (e) { show(indexAt(e.clientX, e.clientY)); });
  stage.addEventListener("pointerdown", function (e) {
    if (e.pointerType === "mouse" && stage.setPointerCapture) {
      try { stage.setPointerCapture(e.pointerId); } catch (_) { /* not capturable */ }
    }
    stage.focus({ preventScroll: true });
    show(indexAt(e.clientX, e.clientY));
  });
  document.addEventListener("keydown", function (e) {
    if (e.target === slider || e.target === rowSlider || e.altKey || e.ctrlKey || e.metaKey) {
      return;
    }
    if (grid) {  // left/right a column, up/down a row; Home/End the ends of the row
      const r = Math.floor(current / cols), c = current % cols;
      const to = { ArrowLeft: [r, c - 1], ArrowRight: [r, c + 1], ArrowUp: [r - 1, c],
                   ArrowDown: [r + 1, c], Home: [r, 0], End: [r, cols - 1] }[e.key];
      if (to) { showAt(to[0], to[1]); e.preventDefault(); }
      return;
    }
    const step = { ArrowLeft: -1, ArrowRight: 1 }[e.key];
    if (step) { show(current + step); e.preventDefault(); }
    else if (e.key === "Home") { show(0); e.preventDefault(); }
    else if (e.key === "End") { show(n - 1); e.preventDefault(); }
  });
  if (grid) {
    slider.max = String(cols - 1);
    slider.setAttribute("aria-label", "column");
    slider.addEventListener("input", function () {
      showAt(Math.floor(current / cols), Number(slider.value));
    });
    rowSlider.max = String(rows - 1);
    rowSlider.hidden = false;
    rowSlider.addEventListener("input", function () {
      showAt(Number(rowSlider.value), current % cols);
    });
    stage.classList.add("grid");
    document.getElementById("hint").textContent = "Move the pointer or a finger over the " +
      "image, or press \u2190 \u2192 \u2191 \u2193, to move the eye across the " + noun +
      " grid.";
  } else {
    slider.max = String(n - 1);
    slider.addEventListener("input", function () { show(Number(slider.value)); });
  }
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
  if (grid) {  // right after the grid's row of the summary
    const dt = document.createElement("dt");
    position = document.createElement("dd");
    position.id = "grid-position";
    dt.textContent = "Shown";
    const after = Array.prototype.find.call(summary.querySelectorAll("dt"), function (d) {
      return / grid$/.test(d.textContent);
    });
    const before = after ? after.nextSibling.nextSibling : null;
    summary.insertBefore(dt, before);
    summary.insertBefore(position, before);
  }
  const body = document.getElementById("provenance-body");
  (data.provenance || []).forEach(function (section) {
    const h = document.createElement("h3");
    h.textContent = section.title;
    const pre = document.createElement("pre");
    pre.textContent = section.text;
    body.appendChild(h);
    body.appendChild(pre);
  });

  if (grid) showAt(Math.floor((rows - 1) / 2), Math.floor((cols - 1) / 2));
  else show(Math.floor((n - 1) / 2));
  fixLabelWidth();
  layout();
  document.body.dataset.ready = cache.length ? "yes" : "no";
})();
