"""Real maps: survey files (surface rasters, point clouds, OpenStreetMap, CityJSON) read with
the field's libraries onto a local metric grid (`grid.Survey`)."""
