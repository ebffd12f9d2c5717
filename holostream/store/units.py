"""What a volume's values are: their units, and whether they are labels.

A reader knows (DICOM CT with its rescale applied is in Hounsfield units; an RT Dose
with its DoseGridScaling in gray); a preprocessing stage may change it (``--rescale``
makes HU of raw CT values); a volume store records it in its ``values`` attribute::

    "values": {"units": "HU" | "Gy" | null, "labels": false}

``units`` null means raw or unknown (NIfTI, MetaImage, raw files and most others carry
no trustworthy value units). ``labels`` true marks a label volume (a segmentation:
integer tissue labels), which is resampled nearest-neighbour and classified by a label
table rather than by value breakpoints.
"""

from __future__ import annotations

from typing import Any

#: Hounsfield units: CT attenuation, water 0, air -1000
HU = "HU"
#: gray: absorbed dose (RT Dose, DoseUnits GY)
GY = "Gy"
#: the store attribute
ATTR = "values"


def source_units(source: Any) -> str | None:
    """The units of a plane source's values (``None``: raw or unknown)."""
    return getattr(source, "units", None)


def source_labels(source: Any) -> bool:
    """Whether a plane source is a label volume."""
    return bool(getattr(source, "labels", False))


def value_attrs(source: Any) -> dict[str, Any]:
    """The ``values`` attribute a store written from ``source`` records."""
    return {"units": source_units(source), "labels": source_labels(source)}


def value_units(store: Any) -> str | None:
    """The units of a volume store's values: ``"HU"``, ``"Gy"``, or ``None`` for raw or
    unknown (also for stores written before units were recorded)."""
    values = dict(getattr(store, "attrs", {}) or {}).get(ATTR) or {}
    return values.get("units")


def is_label_volume(store: Any) -> bool:
    """Whether a volume store is marked as a label volume."""
    values = dict(getattr(store, "attrs", {}) or {}).get(ATTR) or {}
    return bool(values.get("labels", False))


def describe_units(units: str | None) -> str:
    """A human line for ``holostream info``."""
    return {HU: "Hounsfield units (HU)", GY: "gray (Gy, absorbed dose)"}.get(
        units or "", "raw / unknown" if units is None else str(units))
