"""Tie points matched from pixels, guided by the RPCs and the DEM. Builds on
:mod:`..data` and :mod:`..geometry`."""
