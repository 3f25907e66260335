"""CityJSON city models onto the planning grid: the real Delft model (and its agreement with
the Delft lidar), and small synthetic models for versions, geometry types, LoDs and errors."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import laspy
import numpy as np
import pytest
import shapely
from helpers.real_maps import real_map
from pyproj import CRS, Transformer

from gcs_planner.maps import cityjson
from gcs_planner.maps.cityjson import crs_of_reference, read_cityjson
from gcs_planner.maps.grid import WGS84, Bounds, SourceError, SourceOptions, Survey

RD = CRS.from_epsg(28992)
X0, Y0 = 85_000.0, 447_000.0  # RD New, Delft


class Model:
    """A small CityJSON document in real RD coordinates (written with or without transform)."""

    def __init__(self) -> None:
        self.vertices: list[tuple[float, float, float]] = []
        self.objects: dict[str, Any] = {}

    def v(self, x: float, y: float, z: float) -> int:
        self.vertices.append((X0 + x, Y0 + y, z))
        return len(self.vertices) - 1

    def box_solid(self, x0: float, y0: float, x1: float, y1: float, z0: float,
                  z1: float) -> list[Any]:
        """A Solid's boundaries: a box, faces outward."""
        b = [self.v(x0, y0, z0), self.v(x1, y0, z0), self.v(x1, y1, z0), self.v(x0, y1, z0)]
        t = [self.v(x0, y0, z1), self.v(x1, y0, z1), self.v(x1, y1, z1), self.v(x0, y1, z1)]
        faces = [[b[0], b[3], b[2], b[1]], [t[0], t[1], t[2], t[3]]]
        faces += [[b[i], b[(i + 1) % 4], t[(i + 1) % 4], t[i]] for i in range(4)]
        return [[[face] for face in faces]]

    def flat(self, x0: float, y0: float, x1: float, y1: float, z: float) -> list[Any]:
        """A MultiSurface's boundaries: one horizontal rectangle."""
        return [[[self.v(x0, y0, z), self.v(x1, y0, z), self.v(x1, y1, z), self.v(x0, y1, z)]]]

    def add(self, name: str, kind: str, *geometry: dict[str, Any], **extra: Any) -> None:
        self.objects[name] = {"type": kind, "geometry": list(geometry), **extra}

    def doc(self, version: str = "2.0", transform: bool = True,
            reference: str | None = "https://www.opengis.net/def/crs/EPSG/0/7415"
            ) -> dict[str, Any]:
        doc: dict[str, Any] = {"type": "CityJSON", "version": version,
                               "CityObjects": copy.deepcopy(self.objects)}
        if reference is not None:
            doc["metadata"] = {"referenceSystem": reference}
        vertices = np.array(self.vertices)
        if transform:
            translate = vertices.min(axis=0)
            doc["transform"] = {"scale": [0.001, 0.001, 0.001], "translate": translate.tolist()}
            doc["vertices"] = np.round((vertices - translate) / 0.001).astype(int).tolist()
        else:
            doc["vertices"] = vertices.tolist()
        return doc


def solid(boundaries: list[Any], lod: str | float = "1.2") -> dict[str, Any]:
    return {"type": "Solid", "lod": lod, "boundaries": boundaries}


def surfaces(boundaries: list[Any], lod: str | float = "1") -> dict[str, Any]:
    return {"type": "MultiSurface", "lod": lod, "boundaries": boundaries}


def write(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(json.dumps(doc))
    return path


def top_at(survey: Survey, x: float, y: float) -> float:
    """The surface at RD (X0 + x, Y0 + y)."""
    gx, gy = survey.grid.from_crs(RD).transform(X0 + x, Y0 + y)
    res = survey.grid.resolution_m
    return float(survey.surface_m[survey.grid.rows - 1 - round(gy / res), round(gx / res)])


def block() -> Model:
    """A 10 x 10 x 12 m solid building (with a part), a road, a tree, a fence and a group."""
    model = Model()
    model.add("house", "Building", solid(model.box_solid(0, 0, 10, 10, 1, 13)),
              children=["wing"])
    model.add("wing", "BuildingPart", solid(model.box_solid(10, 0, 14, 4, 1, 5)),
              parents=["house"])
    model.add("road", "Road", surfaces(model.flat(-10, -10, 40, -2, 1.0)))
    # A fence: vertical walls only, seen from above a line.
    fence = [[[model.v(20, 0, 1), model.v(30, 0, 1), model.v(30, 0, 3), model.v(20, 0, 3)]]]
    model.add("fence", "GenericCityObject", surfaces(fence))
    model.add("group", "CityObjectGroup", surfaces(model.flat(0, 0, 40, 40, 99)))
    return model


@pytest.mark.parametrize(("version", "transform"), [("1.0", False), ("1.1", False),
                                                    ("1.1", True), ("2.0", True)])
def test_a_solid_building_has_its_top_in_every_version(version: str, transform: bool,
                                                       tmp_path: Path) -> None:
    doc = block().doc(version, transform)
    survey = read_cityjson(write(tmp_path / "block.json", doc), SourceOptions())
    assert top_at(survey, 5, 5) == pytest.approx(13.0)
    assert top_at(survey, 12, 2) == pytest.approx(5.0)
    assert top_at(survey, 25, 0) == pytest.approx(3.0)  # the fence marks its cells
    assert top_at(survey, 25, 20) != pytest.approx(99.0)  # a group is no matter
    assert top_at(survey, 0, -6) == pytest.approx(1.0)  # the road is ground
    assert survey.ground_m is not None and survey.ground_m[0, 0] == pytest.approx(1.0)
    assert survey.counts["buildings"] == 1 and survey.counts["structures"] == 2
    house = max(survey.footprints, key=lambda item: item[1])
    assert house[1] == pytest.approx(13.0)
    assert house[0].area == pytest.approx(100, rel=1e-3)  # its roof; each surface at its top
    assert any(top == pytest.approx(5.0) and shape.area == pytest.approx(16, rel=1e-3)
               for shape, top in survey.footprints)  # the wing's roof


def test_multisurface_lod2_and_the_highest_lod_up_to_2_2(tmp_path: Path) -> None:
    model = Model()
    roof = [[[model.v(0, 0, 8), model.v(10, 0, 8), model.v(5, 10, 11)]],
            [[model.v(0, 0, 2), model.v(10, 0, 2), model.v(10, 0, 8), model.v(0, 0, 8)]]]
    model.add("tower", "Building", solid(model.box_solid(0, 0, 10, 10, 2, 10), lod="1"),
              surfaces(roof, lod="2.2"),
              {"type": "MultiSurface", "lod": "3", "boundaries": model.flat(0, 0, 10, 10, 50)})
    survey = read_cityjson(write(tmp_path / "lods.json", model.doc()), SourceOptions())
    assert max(top for _, top in survey.footprints) == pytest.approx(11.0)
    assert "LoD 2.2 (1)" in survey.notes[0]
    assert top_at(survey, 5, 0) >= 8.0 and np.nanmax(survey.surface_m) == pytest.approx(11.0)


def test_multi_and_composite_solids_and_a_tree_template(tmp_path: Path) -> None:
    model = Model()
    a, b = model.box_solid(0, 0, 5, 5, 0, 6), model.box_solid(5, 0, 10, 5, 0, 9)
    model.add("twins", "Building", {"type": "CompositeSolid", "lod": 1, "boundaries": [a, b]})
    model.add("block", "Building", {"type": "MultiSolid", "lod": 1,
                                    "boundaries": [model.box_solid(20, 0, 25, 5, 0, 4)]})
    reference = model.v(40, 40, 0)
    model.add("tree", "SolitaryVegetationObject", {
        "type": "GeometryInstance", "template": 0, "boundaries": [reference],
        "transformationMatrix": [2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 1]})
    doc = model.doc(version="1.1")
    doc["geometry-templates"] = {
        "templates": [{"type": "MultiSurface", "lod": "2",
                       "boundaries": [[[0, 1, 2]], [[0, 2, 3]]]}],
        "vertices-templates": [[-1, -1, 3], [1, -1, 3], [1, 1, 3], [-1, 1, 3]]}
    survey = read_cityjson(write(tmp_path / "solids.json", doc), SourceOptions())
    assert top_at(survey, 2, 2) == pytest.approx(6.0)
    assert top_at(survey, 7, 2) == pytest.approx(9.0)
    assert top_at(survey, 22, 2) == pytest.approx(4.0)
    assert top_at(survey, 40, 40) == pytest.approx(6.0)  # 3 m scaled by 2
    assert top_at(survey, 41.5, 41.5) == pytest.approx(6.0)
    # Buildings only, no terrain: the cells between them are free ground, not no data.
    assert np.isfinite(survey.surface_m).all()
    assert any("no terrain or land cover" in note for note in survey.notes)


def test_a_tin_relief_is_the_ground_and_outside_the_model_is_no_data(tmp_path: Path) -> None:
    model = Model()
    # Two triangles sloping east: z = 2 at x = 0, 6 at x = 40.
    a, b = model.v(0, 0, 2), model.v(40, 0, 6)
    c, d = model.v(40, 20, 6), model.v(0, 20, 2)
    model.add("terrain", "TINRelief", {"type": "CompositeSurface", "lod": "1",
                                       "boundaries": [[[a, b, c]], [[a, c, d]]]})
    model.add("kiosk", "Building", solid(model.box_solid(50, 0, 54, 4, 4, 8)))
    survey = read_cityjson(write(tmp_path / "tin.json", model.doc()), SourceOptions())
    assert survey.ground_m is not None
    assert top_at(survey, 35, 5) == pytest.approx((2 + 6 + 6) / 3)  # the triangle's mean
    assert top_at(survey, 5, 15) == pytest.approx((2 + 6 + 2) / 3)
    assert top_at(survey, 52, 2) == pytest.approx(8.0)
    assert np.isnan(top_at(survey, 52, 15))  # neither terrain nor structure: no data
    assert survey.counts["no_data_cells"] > 0
    assert np.isfinite(survey.ground_m).all()


def test_a_lod0_footprint_gets_its_measured_height(tmp_path: Path) -> None:
    model = Model()
    model.add("shed", "Building", surfaces(model.flat(0, 0, 6, 6, 0.5), lod=0),
              attributes={"measuredHeight": 4.0})
    model.add("barn", "Building", surfaces(model.flat(10, 0, 16, 6, 0.5), lod="0"))
    survey = read_cityjson(write(tmp_path / "lod0.json", model.doc()),
                           SourceOptions(default_building_height_m=20))
    assert top_at(survey, 3, 3) == pytest.approx(4.5)
    assert top_at(survey, 13, 3) == pytest.approx(20.5)
    assert survey.counts["lod0_buildings"] == 2


def test_a_cityjson_sequence_is_read_feature_by_feature(tmp_path: Path) -> None:
    first, second = Model(), Model()
    first.add("a", "Building", solid(first.box_solid(0, 0, 5, 5, 0, 7)))
    second.add("b", "Building", solid(second.box_solid(10, 0, 15, 5, 0, 9)))
    header = {"type": "CityJSON", "version": "2.0", "CityObjects": {}, "vertices": [],
              "transform": {"scale": [1, 1, 1], "translate": [0, 0, 0]},
              "metadata": {"referenceSystem": "https://www.opengis.net/def/crs/EPSG/0/7415"}}
    lines = [json.dumps(header)]
    for model in (first, second):
        doc = model.doc(transform=False)
        lines.append(json.dumps({"type": "CityJSONFeature", "id": next(iter(model.objects)),
                                 "CityObjects": doc["CityObjects"],
                                 "vertices": doc["vertices"]}))
    path = tmp_path / "seq.city.jsonl"
    path.write_text("\n".join(lines) + "\n")
    survey = read_cityjson(path, SourceOptions())
    assert top_at(survey, 2, 2) == pytest.approx(7.0)
    assert top_at(survey, 12, 2) == pytest.approx(9.0)


@pytest.mark.parametrize(("reference", "horizontal", "vertical"), [
    ("https://www.opengis.net/def/crs/EPSG/0/7415", 28992, "NAP"),
    ("http://www.opengis.net/def/crs/EPSG/0/28992", 28992, None),
    ("urn:ogc:def:crs:EPSG::7415", 28992, "NAP"),
    ("urn:ogc:def:crs:EPSG:9.9.1:7415", 28992, "NAP"),
    ("EPSG:7415", 28992, "NAP"),
    ("urn:ogc:def:crs,crs:EPSG::28992,crs:EPSG::5709", 28992, "NAP"),
    ("http://www.opengis.net/def/crs-compound?1=http://www.opengis.net/def/crs/EPSG/0/28992"
     "&2=http://www.opengis.net/def/crs/EPSG/0/5709", 28992, "NAP"),
])
def test_the_reference_system_in_its_spellings(reference: str, horizontal: int,
                                               vertical: str | None) -> None:
    crs = crs_of_reference({"metadata": {"referenceSystem": reference}})
    parts = crs.sub_crs_list if crs.is_compound else [crs]
    assert parts[0].to_epsg() == horizontal
    if vertical:
        assert vertical in parts[1].name


def test_a_model_without_a_crs_asks_for_map_crs(tmp_path: Path) -> None:
    path = write(tmp_path / "nocrs.json", block().doc(reference=None))
    with pytest.raises(SourceError, match="map.crs"):
        read_cityjson(path, SourceOptions())
    survey = read_cityjson(path, SourceOptions(crs=RD))
    assert top_at(survey, 5, 5) == pytest.approx(13.0)
    assert "no vertical datum" in survey.vertical_datum
    with pytest.raises(SourceError, match="map.crs"):
        read_cityjson(write(tmp_path / "odd.json", block().doc(reference="my own grid")),
                      SourceOptions())


@pytest.mark.parametrize(("content", "message"), [
    ("just text", "not a JSON object"),
    ('{"type": "FeatureCollection", "features": []}', '"type": "CityJSON"'),
    ('{"type": "CityJSON", "version": "0.9", "CityObjects": {}, "vertices": []}',
     "version 0.9"),
    ('{"type": "CityJSON", "version": "2.0", "CityObj', "not JSON"),
    ('{"type": "CityJSON", "version": "2.0", "CityObjects": {}, "vertices": [],'
     ' "metadata": {"referenceSystem": "EPSG:7415"}}', "no city object"),
])
def test_files_that_are_not_city_models_are_one_line_of_error(content: str, message: str,
                                                              tmp_path: Path) -> None:
    path = tmp_path / "x.json"
    path.write_text(content)
    with pytest.raises(SourceError, match=message) as error:
        read_cityjson(path, SourceOptions())
    assert "\n" not in str(error.value)


def test_malformed_geometry_is_one_line_of_error(tmp_path: Path) -> None:
    doc = block().doc()
    doc["CityObjects"]["house"]["geometry"][0]["boundaries"] = [[[[0, 1, 99999]]]]
    with pytest.raises(SourceError, match="vertex"):
        read_cityjson(write(tmp_path / "bad.json", doc), SourceOptions())
    doc["CityObjects"]["house"]["geometry"][0]["type"] = "Sphere"
    with pytest.raises(SourceError, match="house"):
        read_cityjson(write(tmp_path / "bad.json", doc), SourceOptions())


def test_a_file_over_the_size_limit_is_refused_before_reading(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path / "big.json", block().doc())
    monkeypatch.setattr(cityjson, "MAX_CITYJSON_BYTES", 100)
    with pytest.raises(SourceError, match="over the limit"):
        read_cityjson(path, SourceOptions())


def test_bounds_crop_the_model(tmp_path: Path) -> None:
    path = write(tmp_path / "block.json", block().doc())
    to_wgs84 = Transformer.from_crs(RD, WGS84, always_xy=True)
    lon0, lat0 = to_wgs84.transform(X0 + 18, Y0 - 1)
    lon1, lat1 = to_wgs84.transform(X0 + 32, Y0 + 1)
    survey = read_cityjson(path, SourceOptions(bounds=Bounds(lon0, lat0, lon1, lat1, True)))
    assert survey.counts["structures"] == 1 and survey.counts["buildings"] == 0  # the fence
    with pytest.raises(SourceError, match="no building"):
        read_cityjson(path, SourceOptions(bounds=Bounds(X0 - 9, Y0 - 9, X0 - 3, Y0 - 3, False)))
    with pytest.raises(SourceError, match="outside the data"):
        read_cityjson(path, SourceOptions(bounds=Bounds(X0 + 500, Y0, X0 + 600, Y0 + 9, False)))


@pytest.fixture(scope="module")
def delft() -> Survey:
    return read_cityjson(real_map("delft.json"), SourceOptions())


def test_delft_buildings_have_plausible_nap_heights(delft: Survey) -> None:
    assert delft.counts["buildings"] == 160
    assert delft.source_crs.sub_crs_list[0].to_epsg() == 28992
    assert "NAP" in delft.vertical_datum and "5709" in delft.vertical_datum
    assert delft.grid.resolution_m == 0.5
    tops = np.array([top for _, top in delft.footprints])
    assert 0.5 < np.median(tops) < 15 and tops.max() < 40
    assert delft.ground_m is not None and -2 < np.median(delft.ground_m) < 3
    assert np.nanmax(delft.surface_m) == pytest.approx(tops.max())


def test_delft_vertices_are_scaled_and_translated(delft: Survey) -> None:
    raw = json.loads(real_map("delft.json").read_text())
    scale, translate = raw["transform"]["scale"], raw["transform"]["translate"]
    assert np.array(raw["vertices"][0]) * scale + translate == pytest.approx(
        [85027.751, 447448.180, 0.120])
    # A building's vertices, scaled and translated by hand, lie on its footprint and its
    # highest is the footprint's top.
    house = next(o for o in raw["CityObjects"].values() if o["type"] == "Building")
    corners = np.array(raw["vertices"])[_indices(house["geometry"][0]["boundaries"])] * scale \
        + translate
    x, y = delft.grid.from_crs(RD).transform(corners[:, 0], corners[:, 1])
    corner_points = shapely.points(x, y)
    touching = [(shape, top) for shape, top in delft.footprints
                if shapely.distance(shape, corner_points).min() < 0.01]
    outline = shapely.union_all([shape for shape, _ in touching])
    assert shapely.distance(outline, corner_points).max() < 0.01
    assert max(top for _, top in touching) == pytest.approx(corners[:, 2].max(), abs=1e-6)


def _indices(boundaries: Any) -> list[int]:
    if isinstance(boundaries, int):
        return [boundaries]
    return [i for b in boundaries for i in _indices(b)]


def test_delft_lidar_buildings_fall_on_the_cityjson_footprints(tmp_path: Path) -> None:
    """The two Delft sources of one place line up: class-6 (building) lidar points fall on
    or within a metre of the model's building footprints, where the model has data, and fall
    there better than with the points moved 5 m any way."""
    raw = json.loads(real_map("delft.json").read_text())
    full = read_cityjson(real_map("delft.json"), SourceOptions())
    raw["CityObjects"] = {k: v for k, v in raw["CityObjects"].items() if v["type"] == "Building"}
    buildings = read_cityjson(write(tmp_path / "buildings.json", raw), SourceOptions())
    las = laspy.read(real_map("delft_ahn3_1.laz"))
    classes = np.asarray(las.classification)
    building = classes == 6
    x, y = np.asarray(las.x)[building][::10], np.asarray(las.y)[building][::10]
    gx, gy = buildings.grid.from_crs(RD).transform(x, y)
    # Only where the model says something (it covers part of the lidar tile).
    fx, fy = full.grid.from_crs(RD).transform(x, y)
    res = full.grid.resolution_m
    col, row = np.round(fx / res).astype(int), full.grid.rows - 1 - np.round(fy / res).astype(int)
    on_grid = (col >= 0) & (col < full.grid.cols) & (row >= 0) & (row < full.grid.rows)
    modelled = np.zeros(len(x), dtype=bool)
    modelled[on_grid] = np.isfinite(full.surface_m[row[on_grid], col[on_grid]])
    assert modelled.sum() > 1000
    outlines = shapely.union_all([geom for geom, _ in buildings.footprints])
    shapely.prepare(outlines)

    def near(dx: float, dy: float) -> float:
        points = shapely.points(gx[modelled] + dx, gy[modelled] + dy)
        return float((shapely.distance(outlines, points) <= 1.0).mean())

    aligned = near(0, 0)
    assert aligned > 0.9
    assert all(aligned > near(dx, dy) + 0.05 for dx, dy in ((5, 0), (-5, 0), (0, 5), (0, -5)))
    # And ground points (class 2) seldom fall inside a building.
    ground = classes == 2
    x2, y2 = buildings.grid.from_crs(RD).transform(np.asarray(las.x)[ground][::10],
                                                   np.asarray(las.y)[ground][::10])
    assert shapely.contains_xy(outlines, x2, y2).mean() < 0.05
