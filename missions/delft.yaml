# Delft centre from airborne lidar (AHN3, CC0): canals, gabled houses, trees. The LAZ has no
# CRS record: map.crs says it is RD New with NAP heights.
name: delft
map:
  source: data/delft_ahn3_1.laz
  crs: EPSG:7415   # RD New + NAP heights
  resolution_m: 0.5
  ceiling_m: 120.0
vehicle:
  clearance_m: 2.0
start: {lat_deg: 52.0117514, lon_deg: 4.3648368, height_m: 8}
goal: {lat_deg: 52.0120299, lon_deg: 4.3675167, height_m: 8}
link:
  flavor: ardupilot
