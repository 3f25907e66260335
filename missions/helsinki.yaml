# Central Helsinki from OpenStreetMap (ODbL): from the railway square to the market square,
# between buildings whose heights OSM mostly does not give (see `gcs-planner check`).
name: helsinki
map:
  source: data/helsinki.osm.pbf
  resolution_m: 1.0
  ceiling_m: 120.0
vehicle:
  clearance_m: 2.0
start: {lat_deg: 60.1712, lon_deg: 24.9440, height_m: 10}
goal: {lat_deg: 60.1675, lon_deg: 24.9510, height_m: 10}
home:
  alt_m: 10.0   # the ground's height above sea level (OSM has no terrain)
link:
  flavor: px4
