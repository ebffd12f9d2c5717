"""The hardware layer: printing the hologram (see ``docs/hardware.md``).

- :mod:`~holostream.hw.printer`: the printer description (TOML), holding the renderer's
  :class:`~holostream.raycast.camera.PrinterGeometry`; :mod:`~holostream.hw.bands`: the
  colour bands on H1 from the grating equations (SPEC §8); :mod:`~holostream.hw.show`:
  the table of ``holostream printer show``.
- :mod:`~holostream.hw.printer` also describes one-step printers (``[hogels]``,
  :class:`~holostream.params.HogelGeometry`); :mod:`~holostream.hw.one_step_plan`: their
  plan, one exposure per hogel.
- :mod:`~holostream.hw.exposure_plan`: the ordered exposures of a plate;
  :mod:`~holostream.hw.separation`: the image shown for one exposure.
- :mod:`~holostream.hw.devices`: the stage / shutter / display interfaces and the
  hardware errors; drivers :mod:`~holostream.hw.grbl`, :mod:`~holostream.hw.sc10`,
  :mod:`~holostream.hw.smc100` over :mod:`~holostream.hw.serialport` (the link, and
  their shared base), and
  :mod:`~holostream.hw.display`; :mod:`~holostream.hw.rig` builds them.
- :mod:`~holostream.hw.journal` and :mod:`~holostream.hw.job`: resumable, journalled
  exposure jobs; :mod:`~holostream.hw.plates`: the plate registry (a job is tied to a
  plate); :mod:`~holostream.hw.expose`: ``expose`` as a library call
  (:func:`~holostream.hw.expose.run_expose`, :func:`~holostream.hw.expose.printer_show`);
  :mod:`holostream.cli.hardware`: their argument parsing.
- :mod:`~holostream.hw.simulators`: the three controllers and a display program, each
  in its own process on a pseudo-terminal; :mod:`~holostream.hw.print_demo`: the simulated
  printer (``run_print_demo``).

Nothing here is imported by ``import holostream``; import the modules you need.
"""
