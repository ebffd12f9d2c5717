"""``holostream printer show``: the derived geometry of a printer (flat format or
one-step) as a table."""

from __future__ import annotations

from holostream.hw.printer import OneStepPrinter, Printer


def _mm(v: float) -> str:
    return f"{v:+.2f}"


def format_printer(printer: Printer | OneStepPrinter) -> str:
    """Camera track, H1 layout, grating-equation results, bands, stage and devices (a
    one-step printer: :func:`format_one_step`)."""
    if isinstance(printer, OneStepPrinter):
        return format_one_step(printer)
    g, o, p = printer.geometry, printer.optics, printer.plate
    rows: list[tuple[str, str] | str] = []
    rows.append("camera track (the renderer's PrinterGeometry, SPEC §6)")
    s = g.shears()
    rows += [("views N", f"{g.views}"), ("H1 slit width", f"{g.slit_width:g} mm"),
             ("horizontal magnification", f"{g.magnification:g}"),
             ("eyepoint spacing p", f"{g.eyepoint_spacing:g} mm"),
             ("viewing distance D", f"{g.viewing_distance:g} mm"),
             ("view zone width N·p", f"{g.view_zone_width:g} mm"),
             ("H2 width W2", f"{g.h2_width:g} mm"),
             ("field of view 2·atan(W2/2D)", f"{g.field_of_view:.1f}°"),
             ("shear s_0 … s_N−1", f"{s[0]:+.4f} … {s[-1]:+.4f}")]
    slits = printer.slit_positions()
    rows.append("master plate H1")
    rows += [("plate", f"{p.width:g} × {p.height:g} mm"),
             ("slits", f"{g.views} × {g.slit_width:g} mm = {g.h1_width:g} mm, centres "
                       f"{_mm(slits[0])} … {_mm(slits[-1])} mm (view 0 first)")]
    rows.append("grating equations (SPEC §8; angles from the normal, + up)")
    rows += [("laser wavelength", f"{o.laser_wavelength:g} nm"),
             ("illumination angle θ_ill", f"{o.illumination_angle:g}°"),
             ("reference angle θ_ref", f"{o.reference_angle:g}°"),
             ("plate distance S, angle α", f"{o.plate_distance:g} mm, {o.plate_angle:g}°")]
    for t in printer.bands.transitions:
        name = {500.0: "f_500, θ_obj,500, d_500", 590.0: "f_590, θ_obj,590, d_590"}.get(
            t.wavelength, f"spectrum edge {t.wavelength:g} nm")
        rows.append((name, f"{t.frequency:.1f} lines/mm, {t.theta_obj:+.3f}°, "
                           f"{_mm(t.d)} mm"))
    rows.append("bands on H1 (mm from the centre, + up)")
    for b in printer.bands.bands:
        rows.append((f"{b.name} band", f"{_mm(b.low)} … {_mm(b.high)}, height "
                                       f"{b.height:.2f}, centre {_mm(b.centre)}"))
    a = printer.achromatic_band()
    rows.append(("achromatic band (one separation)",
                 f"{_mm(a.low)} … {_mm(a.high)}, height {a.height:.2f}"))
    rows.append("stage (stage coordinates, mm)")
    heights = [b.centre for b in printer.bands.bands] + [0.0]
    for name, ax in printer.stage.items():
        need = [ax.to_stage(float(v)) for v in (slits if name == "x" else heights)]
        lo, hi = min(need), max(need)
        fits = "fits" if ax.min <= lo and hi <= ax.max else "OUT OF TRAVEL"
        rows.append((f"{name}", f"travel {ax.min:g} … {ax.max:g}, H1 centre at {ax.origin:g}, "
                                f"sign {ax.sign:+d}, {ax.steps_per_mm:g} steps/mm; needs "
                                f"{lo:.3f} … {hi:.3f} ({fits})"))
    rows += _devices(printer)
    c = printer.calibration
    rows.append("calibration")
    rows += [("exposure", ", ".join(f"{k} {v:g} s" for k, v in c.exposure.items())),
             ("settle after each move", f"{c.settle:g} s"),
             ("per-view scale", f"{len(c.view_scale)} factors" if c.view_scale else "none")]
    return _table(printer.source, rows)


def _devices(printer: Printer | OneStepPrinter) -> list[tuple[str, str] | str]:
    d = printer.devices
    shutter = d.shutter + (f" ({d.grbl_output} output, dwell step {d.grbl_dwell_step * 1000:g}"
                           " ms)" if d.shutter == "grbl" else "")
    return ["devices",
            ("stage, shutter", f"{d.stage}, {shutter}"),
            ("display", f"{d.display} {d.display_size[0]}×{d.display_size[1]}"
                        + (f" in {d.display_dir}" if d.display_dir else "")),
            ("ports", ", ".join(f"{k}={v}" for k, v in d.ports.items()) or "(give --port)")]


def format_one_step(printer: OneStepPrinter) -> str:
    """Hogel grid, plate, optics, stage (the hogel centres' targets), devices, calibration."""
    h, o, p = printer.hogels, printer.optics, printer.plate
    xs, ys = printer.positions_on_plate()
    rows: list[tuple[str, str] | str] = ["hogels (params.HogelGeometry, the renderer's "
                                         "hogel cameras)"]
    rows += [("grid", f"{h.columns} columns × {h.rows} rows = {h.count} hogels"),
             ("pitch", f"{h.pitch:g} mm ({h.plate_size[0]:g} × {h.plate_size[1]:g} mm)"),
             ("directions per hogel", f"{h.directions[0]} × {h.directions[1]}"),
             ("field of view", f"{h.field_of_view[0]:g}° × {h.field_of_view[1]:g}°"),
             ("centres (x right, y up)", f"x {_mm(xs[0])} … {_mm(xs[-1])}, "
                                         f"y {_mm(ys[0])} (row 0) … {_mm(ys[-1])} mm")]
    rows.append("plate and optics")
    rows += [("plate", f"{p.width:g} × {p.height:g} mm"),
             ("laser", f"{o.laser_wavelength:g} nm (shows the {printer.separation} "
                       "separation)"),
             ("reference beam", f"{o.reference_angle:g}° from the normal, {o.recording}"),
             ("object beam spot", f"{printer.aperture:g} mm square")]
    rows.append("stage (stage coordinates, mm)")
    for name, ax in printer.stage.items():
        need = [ax.to_stage(v) for v in (xs if name == "x" else ys)]
        rows.append((f"{name}", f"travel {ax.min:g} … {ax.max:g}, plate centre at "
                                f"{ax.origin:g}, sign {ax.sign:+d}, {ax.steps_per_mm:g} "
                                f"steps/mm; needs {min(need):.3f} … {max(need):.3f}"))
    rows += _devices(printer)
    c = printer.calibration
    rows += ["calibration", ("exposure per hogel", f"{c.exposure:g} s"),
             ("settle after each move", f"{c.settle:g} s")]
    return _table(printer.source, rows)


def _table(source: str, rows: list[tuple[str, str] | str]) -> str:
    width = max(len(r[0]) for r in rows if isinstance(r, tuple)) + 2
    lines = [f"printer: {source}"]
    for r in rows:
        if isinstance(r, str):
            lines += ["", r]
        else:
            lines.append(f"  {r[0]:<{width}}{r[1]}")
    return "\n".join(lines)
