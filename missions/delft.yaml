# Delft centre from airborne lidar (AHN3, CC0): canals, gabled houses, trees. The LAZ has no
# CRS record: map.crs says it is RD New (its heights are NAP metres).
name: delft
map:
  source: data/delft_ahn3_1.laz
  crs: EPSG:28992
  resolution_m: 0.5
  ceiling_m: 120.0
vehicle:
  clearance_m: 2.0
start: {lat_deg: 52.010746, lon_deg: 4.364975, height_m: 8}
goal: {lat_deg: 52.012610, lon_deg: 4.367409, height_m: 8}
link:
  flavor: ardupilot
