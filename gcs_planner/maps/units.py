"""Which CRS a survey file is read in, and what its heights are (unit, datum): shared by the
raster and point-cloud readers."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pyproj import CRS, Transformer

from .grid import WGS84, LocalGrid, SourceError, SourceOptions, crs_label, horizontal_unit_m

__all__ = ["Heights", "extent_m", "heights_of", "horizontal_crs", "source_crs", "unit_m_named"]

_FEET = 0.3048
_US_FEET = 1200 / 3937
_UNIT_NAMES_M = {
    "m": 1.0, "metre": 1.0, "meter": 1.0, "metres": 1.0, "meters": 1.0,
    "ft": _FEET, "foot": _FEET, "feet": _FEET, "international foot": _FEET,
    "us survey foot": _US_FEET, "us-ft": _US_FEET, "ftus": _US_FEET, "us_survey_foot": _US_FEET,
    "foot_us": _US_FEET, "us foot": _US_FEET,
}


@dataclass(frozen=True)
class Heights:
    """How a file's heights become metres above mean sea level."""

    unit_m: float
    """Metres per height unit."""
    datum: str
    """For Survey.vertical_datum: the vertical CRS, or what was assumed."""
    note: str | None
    """One line for Survey.notes when something was assumed."""


def unit_m_named(name: str) -> float | None:
    """Metres per unit for a unit's name as files spell it ('metre', 'ft', 'US survey foot');
    None when unknown."""
    return _UNIT_NAMES_M.get(name.strip().lower())


def source_crs(file_crs: CRS | None, missing: str, options: SourceOptions,
               name: str) -> tuple[CRS, tuple[str, ...]]:
    """The CRS to read `name` in: map.crs over the file's own, else the file's; SourceError
    (`name` `missing`, asking for map.crs) when neither is there or the file's cannot be placed
    on the Earth.
    Returns it with a note when map.crs replaced a different CRS of the file."""
    if options.crs is not None:
        _check_placeable(options.crs, "map.crs")
        if file_crs is not None and not file_crs.equals(options.crs, ignore_axis_order=True):
            return options.crs, (f"map.crs {crs_label(options.crs)} used over the file's own "
                                 f"{crs_label(file_crs)}",)
        return options.crs, ()
    if file_crs is None:
        raise SourceError(f"{name} {missing}; give map.crs: EPSG:N (the CRS of its coordinates)")
    horizontal = horizontal_crs(file_crs)
    if not (horizontal.is_projected or horizontal.is_geographic):
        raise SourceError(f"{name} has a local CRS ({file_crs.name}) that is not tied to the "
                          "Earth; give map.crs: EPSG:N")
    return file_crs, ()


def horizontal_crs(crs: CRS) -> CRS:
    """The 2D horizontal part of a CRS (a compound's first; a 3D CRS's 2D form): what x, y
    transform in, so that PROJ never looks for a vertical transformation."""
    if crs.is_compound:
        return crs.sub_crs_list[0]
    if len(crs.axis_info) == 3 and (crs.is_geographic or crs.is_projected):
        return crs.to_2d()
    return crs


def heights_of(crs: CRS, declared_unit_m: float | None = None, declared_unit: str = "",
               declared_datum: str | None = None) -> Heights:
    """The unit and datum of the heights: a compound CRS's vertical part, a 3D CRS's height
    axis (ellipsoidal), what the file declares beside its CRS (a band's unit, GeoTIFF vertical
    keys), else assumed: the horizontal unit when that is feet, metres otherwise."""
    if crs.is_compound and len(crs.sub_crs_list) > 1:
        vertical = crs.sub_crs_list[1]
        return Heights(float(vertical.axis_info[0].unit_conversion_factor), crs_label(vertical),
                       None)
    if len(crs.axis_info) == 3:
        factor = float(crs.axis_info[2].unit_conversion_factor)
        return Heights(factor, f"ellipsoidal heights of {crs_label(crs)}",
                       "heights are above the ellipsoid, not mean sea level (off by the geoid "
                       "undulation, up to tens of metres)")
    if declared_unit_m is not None:
        datum = declared_datum or (
            f"unknown (heights in {declared_unit}, assumed above mean sea level)")
        note = None if declared_datum else (
            f"no vertical CRS: heights taken as {declared_unit} (as the file says) above mean "
            "sea level")
        return Heights(declared_unit_m, datum, note)
    if declared_datum is not None:
        return Heights(1.0, declared_datum, None)
    horizontal_m = horizontal_unit_m(crs)
    if horizontal_m is not None and not math.isclose(horizontal_m, 1.0, rel_tol=1e-9):
        unit = horizontal_crs(crs).axis_info[0].unit_name
        return Heights(horizontal_m, f"unknown (assumed {unit} above mean sea level)",
                       f"no vertical CRS: heights assumed in {unit}, as the horizontal axes, "
                       "above mean sea level")
    return Heights(1.0, "unknown (assumed metres above mean sea level)",
                   "no vertical CRS: heights assumed metres above mean sea level")


def extent_m(crs: CRS, box: tuple[float, float, float, float]) -> tuple[float, float]:
    """Width and height in metres of a box of `crs` (x_min, y_min, x_max, y_max), measured in
    a local frame at its centre (degrees and feet alike)."""
    lon0, lat0 = Transformer.from_crs(crs, WGS84, always_xy=True).transform(
        (box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    local = LocalGrid(float(lat0), float(lon0), 1.0, 1, 1)
    x0, y0, x1, y1 = local.from_crs(crs).transform_bounds(*box, densify_pts=21)
    return float(x1 - x0), float(y1 - y0)


def _check_placeable(crs: CRS, what: str) -> None:
    horizontal = horizontal_crs(crs)
    if not (horizontal.is_projected or horizontal.is_geographic):
        raise SourceError(f"{what} {crs_label(crs)} is neither projected nor geographic")
