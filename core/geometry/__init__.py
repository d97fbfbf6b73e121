"""Geometry: RPC models and their file formats, DEMs and vertical datums,
geodesy, ray tracing onto a DEM and intersection angles.

Lon, lat in degrees and heights in metres above the WGS84 ellipsoid; image
coordinates (sample, line) in pixels in the RPC's own convention. Imports
nothing of the other stages."""
