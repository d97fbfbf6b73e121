"""Numerical core of rpcblock.

Nothing in this package imports ``qgis``: it takes and returns numpy arrays and
small dataclasses, so it can be used and tested without QGIS.
"""
