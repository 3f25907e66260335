"""Real maps: survey files (surface rasters, point clouds, OpenStreetMap, CityJSON) read with
the field's libraries onto a local metric grid (`grid.Survey`); `read_source` tells the kind
from the file's first bytes, never from its name."""

from __future__ import annotations

from pathlib import Path

from .grid import SourceError, SourceOptions, Survey

__all__ = ["SourceError", "SourceOptions", "Survey", "read_source", "source_kind"]

_HEAD_BYTES = 4096


def source_kind(path: Path) -> str:
    """"point cloud", "raster", "OpenStreetMap" or "CityJSON", from the file's contents (JSON
    is taken for CityJSON and compressed files for OSM: their readers refuse what is not);
    "raster" for anything else (GDAL knows more formats than any list here)."""
    try:
        with path.open("rb") as file:
            head = file.read(_HEAD_BYTES)
    except OSError as exc:
        raise SourceError(f"{path}: cannot read ({exc.strerror})") from None
    if not head:
        raise SourceError(f"{path}: empty file")
    if head.startswith(b"LASF"):
        return "point cloud"
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return "raster"
    if b"OSMHeader" in head[:64]:
        return "OpenStreetMap"  # PBF: a BlobHeader of type OSMHeader comes first
    if head.startswith((b"\x1f\x8b", b"BZh", b"\xff\xe0\x04o5m2")):
        return "OpenStreetMap"  # .osm.gz, .osm.bz2, .o5m: the OSM reader says if it is not
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if text.startswith(b"<") and b"<osm" in head:
        return "OpenStreetMap"
    if text.startswith((b"{", b"[")):
        return "CityJSON"  # its "type" may come last: the reader checks it
    return "raster"


def read_source(path: Path, options: SourceOptions) -> Survey:
    """The survey of a source file; SourceError (one line) when it cannot be one."""
    kind = source_kind(path)
    if kind == "point cloud":
        from .pointcloud import read_point_cloud

        return read_point_cloud(path, options)
    if kind == "OpenStreetMap":
        from .osm import read_osm

        return read_osm(path, options)
    if kind == "CityJSON":
        from .cityjson import read_cityjson

        return read_cityjson(path, options)
    from .raster import read_raster

    return read_raster(path, options)
