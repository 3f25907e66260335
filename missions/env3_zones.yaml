# env3 with two keep-out zones across its usual path (docs/zones.md): a crane's reach over the
# gap between the compounds and a circle around a work site south of the east compound. Both
# reach the sky (no floor, no ceiling), so the path goes around them, and fly uploads them as
# exclusion fences. Written by hand from env3.yaml (scripts/make_envs.py writes env1-env4).
name: env3_zones
map:
  image: env3.png
  resolution_m: 1.0
  max_height_m: 60.0
  ceiling_m: 120.0
  invert: true
vehicle:
  clearance_m: 2.0
start: [550, 10, 5]
goal: [5, 250, 5]
home:
  lat_deg: -0.3142
  lon_deg: -78.4437
  alt_m: 2500
link:
  flavor: px4
zones:
  - id: crane-3
    polygon: [[280, 100], [360, 95], [380, 190], [300, 205]]
  - id: works
    circle: {center: [480, 36], radius_m: 20}
