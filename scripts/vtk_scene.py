"""VTK's fixed-point ray caster set up like holostream's sweep, for the benchmarks.

``vtk`` is not a project dependency (``pip install vtk`` to compare); this module imports
only numpy and vtk, so that a whole VTK process (``python scripts/vtk_scene.py JOB.json``)
pays for nothing of holostream's.

:func:`scene` builds ``vtkFixedPointVolumeRayCastMapper`` offscreen with a parallel
projection rotated by each view's angle ``atan(s_i)`` (which costs VTK as much as a
shear), the same scalar opacity mapping with gradient opacity ``min(1, |∇d|/g_ref)``,
the same Phong coefficients and headlight, and a sample distance of ``sz/S``; VTK
computes its gradients itself, in the first render. ``scripts/bench_kernel.py`` and
``scripts/bench_render.py`` time it in their own process; ``scripts/bench_vs_vtk.py``
runs it as a whole process (this file's ``main``): read the volume (a raw file), render
each view, write each view as a PNG, print the phases as one JSON line.
"""

from __future__ import annotations

import time

T_START = time.perf_counter()

import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402


@dataclass
class Scene:
    """A ready VTK pipeline: ``place(shear)`` aims the camera, ``window.Render()`` draws."""

    vtk: Any
    window: Any
    mapper: Any
    place: Any

    def grab(self) -> np.ndarray:
        """The last rendered image, (H, W, channels) uint8, top row first."""
        from vtk.util import numpy_support

        grab = self.vtk.vtkWindowToImageFilter()
        grab.SetInput(self.window)
        grab.Update()
        w, h = self.window.GetSize()
        shot = numpy_support.vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars())
        return shot.reshape(h, w, -1)[::-1]


def scene(vol: np.ndarray, spacing, g_ref: float | None, size: tuple[int, int], *,
          tf: list[tuple[float, float]], colours: list[tuple[float, tuple]] | None,
          material: tuple[float, float, float, float], background, light_colour,
          viewing_distance: float, sample_distance: float,
          lights: list[tuple[str, tuple, tuple | None]] | None = None) -> Scene | None:
    """VTK's ray caster on ``vol`` (Z, Y, X) with spacing ``(sz, sy, sx)`` mm, or ``None``
    when ``vtk`` is not installed. ``tf``: the opacity mapping's points; ``colours``: tissue
    colours ``(value, rgb)``, each from its value up (piecewise constant; default white);
    ``material``: ``(k_a, k_d, k_s, n)``; ``g_ref`` None: no gradient opacity; ``lights``
    (default one headlight of ``light_colour``): ``(kind, colour, vector)`` as holostream's
    shading gives them, headlights at the eye and directional lights fixed in the scene
    (``vector`` toward the light)."""
    try:
        import vtk
        from vtk.util import numpy_support
    except ImportError:
        return None
    nz, ny, nx = vol.shape
    sz, sy, sx = spacing
    img = vtk.vtkImageData()
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(sx, sy, sz)
    # the fixed-point mapper takes 8/16-bit scalars: float volumes are rounded to uint16
    if vol.dtype not in (np.uint8, np.int8, np.uint16, np.int16):
        vol = np.clip(np.rint(vol), 0, 65535).astype(np.uint16)
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(
        np.ascontiguousarray(vol).ravel(), deep=True,
        array_type=numpy_support.get_vtk_array_type(vol.dtype)))
    opacity_tf = vtk.vtkPiecewiseFunction()
    for v, a in tf:
        opacity_tf.AddPoint(v, a)
    gradient_tf = vtk.vtkPiecewiseFunction()
    if g_ref is None:
        gradient_tf.AddPoint(0.0, 1.0)
        gradient_tf.AddPoint(1e6, 1.0)
    else:
        gradient_tf.AddPoint(0.0, 0.0)
        gradient_tf.AddPoint(g_ref, 1.0)
        gradient_tf.AddPoint(100 * g_ref, 1.0)
    colour_tf = vtk.vtkColorTransferFunction()
    if not colours:
        colour_tf.AddRGBPoint(0.0, 1.0, 1.0, 1.0)
        colour_tf.AddRGBPoint(65535.0, 1.0, 1.0, 1.0)
    else:
        for n, (value, rgb) in enumerate(colours):
            colour_tf.AddRGBPoint(value, *rgb)
            end = colours[n + 1][0] if n + 1 < len(colours) else 65535.0
            colour_tf.AddRGBPoint(math.nextafter(end, -math.inf), *rgb)
    prop = vtk.vtkVolumeProperty()
    prop.SetScalarOpacity(opacity_tf)
    prop.SetGradientOpacity(gradient_tf)
    prop.SetColor(colour_tf)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOn()
    k_a, k_d, k_s, n_spec = material
    prop.SetAmbient(k_a)
    prop.SetDiffuse(k_d)
    prop.SetSpecular(k_s)
    prop.SetSpecularPower(n_spec)
    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.SetAutoAdjustSampleDistances(0)
    mapper.SetLockSampleDistanceToInputSpacing(0)
    mapper.SetSampleDistance(sample_distance)
    mapper.SetImageSampleDistance(1.0)
    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)
    ren = vtk.vtkRenderer()
    ren.AddVolume(volume)
    ren.SetBackground(*background)
    centre = np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz]) / 2.0
    for kind, colour, vector in lights or [("headlight", light_colour, None)]:
        light = vtk.vtkLight()
        light.SetColor(*colour)
        if kind == "headlight":
            light.SetLightTypeToHeadlight()
        elif kind == "directional":
            toward = np.asarray(vector, float) / np.linalg.norm(vector)
            light.SetLightTypeToSceneLight()
            light.SetPositional(False)
            light.SetFocalPoint(*centre)
            light.SetPosition(*(centre + 1000.0 * toward))
        else:
            raise SystemExit(f"vtk_scene: no VTK counterpart for a {kind} light")
        ren.AddLight(light)
    window = vtk.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.SetSize(*size)
    window.AddRenderer(ren)
    camera = ren.GetActiveCamera()
    camera.ParallelProjectionOn()
    camera.SetParallelScale(size[1] * sy / 2.0)
    d = viewing_distance

    def place(shear: float) -> None:
        phi = math.atan(shear)
        camera.SetFocalPoint(*centre)
        camera.SetPosition(*(centre + d * np.array([math.sin(phi), 0.0, -math.cos(phi)])))
        camera.SetViewUp(0.0, -1.0, 0.0)
        ren.ResetCameraClippingRange()

    return Scene(vtk, window, mapper, place)


def main() -> None:
    """A whole VTK process: ``python scripts/vtk_scene.py JOB.json``.

    ``JOB.json`` names the raw volume (``raw``, ``shape`` (Z, Y, X), ``dtype``), its
    ``spacing``, the mapping (``tf``, ``g_ref``, ``colours``), the shading (``material``,
    ``background``, ``light_colour``, ``viewing_distance``), ``sample_distance``, the views'
    ``shears``, the image ``size`` (W, H) and the ``out`` folder for ``view-NNNN.png``.
    Prints ``{"imports", "read", "setup", "views", "write", "total"}`` in seconds (``views``
    includes the first render's gradients) as one JSON line on stdout.
    """
    job = json.loads(Path(sys.argv[1]).read_text())
    import vtk  # noqa: F401  (the import is VTK's start-up: timed as such)

    t_imports = time.perf_counter()
    vol = np.fromfile(job["raw"], dtype=job["dtype"]).reshape(job["shape"])
    t_read = time.perf_counter()
    sc = scene(vol, job["spacing"], job["g_ref"], tuple(job["size"]), tf=job["tf"],
               colours=job["colours"], material=tuple(job["material"]),
               background=job["background"], light_colour=job["light_colour"],
               viewing_distance=job["viewing_distance"], sample_distance=job["sample_distance"])
    assert sc is not None
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    grab = sc.vtk.vtkWindowToImageFilter()
    grab.SetInput(sc.window)
    grab.ShouldRerenderOff()  # read the view just rendered (by default it renders again)
    grab.ReadFrontBufferOff()
    writer = sc.vtk.vtkPNGWriter()
    writer.SetInputConnection(grab.GetOutputPort())
    t_setup = time.perf_counter()
    render_s = write_s = 0.0
    for v, shear in enumerate(job["shears"]):
        t0 = time.perf_counter()
        sc.place(shear)
        sc.window.Render()
        t1 = time.perf_counter()
        grab.Modified()
        writer.SetFileName(str(out / f"view-{v:04d}.png"))
        writer.Write()
        render_s += t1 - t0
        write_s += time.perf_counter() - t1
    end = time.perf_counter()
    print(json.dumps({"imports": t_imports - T_START, "read": t_read - t_imports,
                      "setup": t_setup - t_read, "views": render_s, "write": write_s,
                      "total": end - T_START, "threads": sc.mapper.GetNumberOfThreads(),
                      "version": sc.vtk.vtkVersion.GetVTKVersion()}))


if __name__ == "__main__":
    main()
