"""OpenStreetMap buildings onto the planning grid: the real Helsinki extract, and small
synthetic extracts (OSM XML written here) for courtyards, units, levels, parts and errors."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import osmium
import pytest
import shapely
from helpers.real_maps import real_map
from pyproj import CRS, Transformer

from gcs_planner.maps.grid import WGS84, Bounds, SourceError, SourceOptions, Survey
from gcs_planner.maps.osm import parse_height_m, read_osm

LAT0, LON0 = 60.0, 25.0
M_PER_DEG_LAT = 111_320.0


def lonlat(east_m: float, north_m: float) -> tuple[float, float]:
    return (LON0 + east_m / (M_PER_DEG_LAT * math.cos(math.radians(LAT0))),
            LAT0 + north_m / M_PER_DEG_LAT)


class OsmXml:
    """A tiny OSM XML extract: squares as closed ways, multipolygon relations."""

    def __init__(self) -> None:
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self.relations: list[str] = []
        self.next_id = 1

    def _id(self) -> int:
        self.next_id += 1
        return self.next_id

    def ring(self, x0: float, y0: float, x1: float, y1: float) -> list[int]:
        ids = []
        for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
            lon, lat = lonlat(x, y)
            ids.append(self._id())
            self.nodes.append(f'<node id="{ids[-1]}" version="1" lat="{lat:.8f}" '
                              f'lon="{lon:.8f}"/>')
        return [*ids, ids[0]]

    def way(self, ring: list[int], **tags: str) -> int:
        way_id = self._id()
        refs = "".join(f'<nd ref="{n}"/>' for n in ring)
        self.ways.append(f'<way id="{way_id}" version="1">{refs}{_tags(tags)}</way>')
        return way_id

    def building(self, box: tuple[float, float, float, float], **tags: str) -> int:
        return self.way(self.ring(*box), **tags)

    def multipolygon(self, outer: tuple[float, float, float, float],
                     inner: tuple[float, float, float, float], **tags: str) -> None:
        outer_way, inner_way = self.way(self.ring(*outer)), self.way(self.ring(*inner))
        members = (f'<member type="way" ref="{outer_way}" role="outer"/>'
                   f'<member type="way" ref="{inner_way}" role="inner"/>')
        tags = {"type": "multipolygon", **tags}
        self.relations.append(f'<relation id="{self._id()}" version="1">{members}'
                              f'{_tags(tags)}</relation>')

    def write(self, path: Path, bounds: tuple[float, float, float, float] | None = None) -> Path:
        head = ""
        if bounds is not None:
            (lon0, lat0), (lon1, lat1) = lonlat(*bounds[:2]), lonlat(*bounds[2:])
            head = f'<bounds minlat="{lat0}" minlon="{lon0}" maxlat="{lat1}" maxlon="{lon1}"/>'
        path.write_text("<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\">"
                        + head + "".join(self.nodes + self.ways + self.relations) + "</osm>\n")
        return path


def _tags(tags: dict[str, str]) -> str:
    return "".join(f'<tag k="{_key(k)}" v="{v}"/>' for k, v in tags.items())


def _key(name: str) -> str:
    """building_levels -> building:levels (keyword arguments cannot hold a colon)."""
    return name.replace("building_", "building:").replace("roof_", "roof:")


def top_at(survey: Survey, east_m: float, north_m: float) -> float:
    """The surface at a point given in metres from (LAT0, LON0)."""
    lon, lat = lonlat(east_m, north_m)
    x, y = survey.grid.from_crs(WGS84).transform(lon, lat)
    col = round(x / survey.grid.resolution_m)
    row = survey.grid.rows - 1 - round(y / survey.grid.resolution_m)
    return float(survey.surface_m[row, col])


@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> Path:
    osm = OsmXml()
    # A: a block with a courtyard, 40 ft tall.
    osm.multipolygon((0, 0, 40, 40), (10, 10, 30, 30), building="apartments", height="40 ft")
    # B: 4 levels and a roof level.
    osm.building((60, 0, 70, 10), building="yes", building_levels="4", roof_levels="1")
    # C: an outline with no height, described by two parts; the east part over a passage.
    osm.building((0, 60, 30, 70), building="yes")
    osm.building((0, 60, 15, 70), building_part="yes", height="12")
    osm.building((15, 60, 30, 70), building_part="yes", height="9", min_height="4")
    # D: no height at all; E: not a building; F: a nonsense height.
    osm.building((60, 60, 70, 70), building="yes")
    osm.building((90, 0, 100, 10), building="no", height="50")
    osm.building((90, 60, 100, 70), building="yes", height="tall")
    return osm.write(tmp_path_factory.mktemp("osm") / "town.osm")


@pytest.fixture(scope="module")
def town_map(town: Path) -> Survey:
    return read_osm(town, SourceOptions(ground_alt_m=100.0, default_building_height_m=20.0))


@pytest.mark.parametrize(("text", "metres"), [
    ("12", 12.0), ("12 m", 12.0), ("12.5m", 12.5), ("12,5", 12.5), ("40 ft", 12.192),
    ("40'", 12.192), ("12'6\"", 3.81), ("10;12", 12.0), (" 7 metres", 7.0),
    ("tall", None), ("-3", None), ("0", None), ("5000", None), ("12 parsecs", None), ("", None),
    (None, None), ("nan", None),
])
def test_heights_are_read_in_their_units_and_nonsense_is_missing(
        text: str | None, metres: float | None) -> None:
    assert parse_height_m(text) == (pytest.approx(metres) if metres is not None else None)


def test_a_courtyard_is_free_and_the_block_has_its_height_in_feet(town_map: Survey) -> None:
    assert top_at(town_map, 5, 5) == pytest.approx(100 + 12.192, abs=1e-3)
    assert top_at(town_map, 20, 20) == 100.0  # the courtyard (inner ring)


def test_levels_and_roof_levels_times_the_level_height(town_map: Survey) -> None:
    assert top_at(town_map, 65, 5) == pytest.approx(100 + 5 * 3.0)


def test_parts_describe_their_building_and_a_passage_is_solid(town_map: Survey) -> None:
    assert top_at(town_map, 7, 65) == pytest.approx(112.0)
    assert top_at(town_map, 23, 65) == pytest.approx(109.0)  # over a passage: solid
    assert town_map.counts["passages"] == 1
    assert any("start above the ground" in note for note in town_map.notes)


def test_a_building_without_height_gets_the_default_and_the_notes_count_it(
        town_map: Survey) -> None:
    assert top_at(town_map, 65, 65) == pytest.approx(120.0)
    assert top_at(town_map, 95, 65) == pytest.approx(120.0)  # "tall": unreadable
    assert top_at(town_map, 95, 5) == 100.0  # building=no is no building
    # D and F were guessed; C's outline needed no guess (its parts carry heights).
    assert "2 of 5 buildings had no height; given 20 m" in town_map.notes
    assert town_map.counts["unreadable_heights"] == 1
    assert town_map.ground_m is None and town_map.kind == "OpenStreetMap"


def test_footprints_are_in_grid_metres_with_their_tops(town_map: Survey) -> None:
    assert isinstance(town_map.footprints, list)
    tops = sorted(round(top, 3) for _, top in town_map.footprints)
    assert tops == [109.0, 112.0, 112.192, 115.0, 120.0, 120.0]
    block = next(geom for geom, top in town_map.footprints if round(top, 3) == 112.192)
    assert block.area == pytest.approx(40 * 40 - 20 * 20, rel=0.01)  # with its courtyard


def test_a_pbf_named_anything_is_read_from_its_contents(town: Path, tmp_path: Path) -> None:
    pbf = tmp_path / "town.data"
    with osmium.SimpleWriter(osmium.io.File(str(pbf), "pbf")) as writer:
        for obj in osmium.FileProcessor(town):
            writer.add(obj)
    survey = read_osm(pbf, SourceOptions())
    assert survey.counts["buildings"] == 5


def test_bounds_crop_the_map_and_empty_bounds_are_an_error(town: Path, tmp_path: Path) -> None:
    (lon0, lat0), (lon1, lat1) = lonlat(55, -5), lonlat(75, 15)
    survey = read_osm(town, SourceOptions(bounds=Bounds(lon0, lat0, lon1, lat1, wgs84=True)))
    assert survey.counts["buildings"] == 1  # B only
    assert survey.grid.cols * survey.grid.resolution_m == pytest.approx(21, abs=1.5)
    with pytest.raises(SourceError, match="lie outside the data"):
        (lon0, lat0), (lon1, lat1) = lonlat(500, 500), lonlat(600, 600)
        read_osm(town, SourceOptions(bounds=Bounds(lon0, lat0, lon1, lat1, wgs84=True)))
    # Inside the extract's declared bounds, but where no building stands.
    osm = OsmXml()
    osm.building((0, 0, 10, 10), building="yes")
    declared = osm.write(tmp_path / "declared.osm", bounds=(-100, -100, 300, 300))
    (lon0, lat0), (lon1, lat1) = lonlat(100, 100), lonlat(200, 200)
    with pytest.raises(SourceError, match="no building in lon"):
        read_osm(declared, SourceOptions(bounds=Bounds(lon0, lat0, lon1, lat1, wgs84=True)))


def test_bounds_in_another_crs_are_in_map_crs(town: Path) -> None:
    finland = CRS.from_epsg(3067)  # ETRS-TM35FIN, metres
    to_tm = Transformer.from_crs(WGS84, finland, always_xy=True)
    x0, y0 = to_tm.transform(*lonlat(55, -5))
    x1, y1 = to_tm.transform(*lonlat(75, 15))
    survey = read_osm(town, SourceOptions(crs=finland, bounds=Bounds(x0, y0, x1, y1, False)))
    assert survey.counts["buildings"] == 1


@pytest.mark.parametrize("content", [
    b"hello, this is not a map\n", b"",
    b"\x00\x00\x00\x0d\n\tOSMHeader" + bytes(range(256)) * 4,  # a PBF's start, then garbage
    b"<?xml version='1.0'?><osm version='0.6'><node id='1' lat='1' lon=",  # cut short
])
def test_a_file_that_is_not_osm_is_one_line_of_error(content: bytes, tmp_path: Path) -> None:
    path = tmp_path / "map.osm.pbf"
    path.write_bytes(content)
    with pytest.raises(SourceError) as error:
        read_osm(path, SourceOptions())
    assert "\n" not in str(error.value)


def test_a_truncated_real_extract_is_one_line_of_error(tmp_path: Path) -> None:
    data = real_map("helsinki.osm.pbf").read_bytes()
    path = tmp_path / "cut.osm.pbf"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError) as error:
        read_osm(path, SourceOptions())
    assert "\n" not in str(error.value)


def test_an_extract_without_buildings_is_an_error(tmp_path: Path) -> None:
    osm = OsmXml()
    osm.way(osm.ring(0, 0, 10, 10), highway="footway")
    with pytest.raises(SourceError, match="no building"):
        read_osm(osm.write(tmp_path / "streets.osm"), SourceOptions())


@pytest.fixture(scope="module")
def helsinki() -> tuple[Survey, float]:
    path = real_map("helsinki.osm.pbf")
    start = time.perf_counter()
    survey = read_osm(path, SourceOptions())
    return survey, time.perf_counter() - start


def test_helsinki_sees_its_433_building_ways_and_notes_the_guesses(
        helsinki: tuple[Survey, float]) -> None:
    survey, seconds = helsinki
    assert survey.counts["building_ways"] == 433
    assert survey.counts["part_ways"] + survey.counts["building_parts"] > 0
    guessed = survey.counts["buildings_without_height"]
    assert 0 < guessed < survey.counts["buildings"]
    assert (f"{guessed} of {survey.counts['buildings']} buildings had no height; given 20 m"
            in survey.notes)
    assert seconds < 2.0
    assert survey.grid.resolution_m == 1.0
    assert np.isfinite(survey.surface_m).all() and survey.surface_m.min() == 0.0


def test_a_helsinki_building_with_a_height_has_that_top(helsinki: tuple[Survey, float]) -> None:
    survey, _ = helsinki
    tall = [(way.id, float(way.tags["height"]), [(n.lon, n.lat) for n in way.nodes])
            for way in osmium.FileProcessor(real_map("helsinki.osm.pbf")).with_locations()
            .with_filter(osmium.filter.KeyFilter("height"))
            if way.type_str() == "w" and "building" in way.tags
            and way.tags["height"].replace(".", "").isdigit() and way.is_closed()
            and all(node.location.valid() for node in way.nodes)]
    assert tall
    checked = exact = 0
    transformer = survey.grid.from_crs(WGS84)
    for _, height, ring in tall:
        x, y = transformer.transform(*np.array(ring).T)
        inner = shapely.Polygon(np.column_stack([x, y])).buffer(-1.5)
        if inner.is_empty:
            continue
        # The footprint's cells hold its height, or a taller overlapping building's.
        point = inner.representative_point()
        col = round(point.x)
        row = survey.grid.rows - 1 - round(point.y)
        if 0 <= row < survey.grid.rows and 0 <= col < survey.grid.cols:
            assert survey.surface_m[row, col] >= height - 1e-3
            checked += 1
            exact += survey.surface_m[row, col] == pytest.approx(height)
            checked_tops = [top for geom, top in survey.footprints if geom.contains(point)]
            assert max(checked_tops) >= height - 1e-3
    assert checked >= 5 and exact >= checked // 2
