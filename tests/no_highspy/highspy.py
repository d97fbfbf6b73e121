"""Stands in for highspy under ``pytest --hide-highspy``: the qgis_process
runs of the tests then behave as on a plain QGIS install."""

raise ImportError("highspy is hidden by the test run (--hide-highspy)")
