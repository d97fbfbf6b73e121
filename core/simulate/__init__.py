"""Physically based simulation of satellite image blocks.

A pushbroom line camera on a circular orbit around the WGS84 ellipsoid (three-
line cameras: forward, nadir, backward), vendor errors (attitude biases and
drifts, ephemeris offsets), vendor RPCs fitted terrain-independently to the
erroneous camera, a seeded analytic terrain with reference DEMs of chosen
errors, and GCPs and tie points measured with image noise. Used for the demo,
for accuracy tests and to plan blocks. Nothing here imports qgis.
"""
