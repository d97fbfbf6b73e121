#!/usr/bin/env python3
"""Write styles/adjusted_points.qml (the style rpcblock applies to OUTPUT_POINTS)
for users who load the layer themselves:

    source scripts/env.sh && .venv/bin/python scripts/build_styles.py
"""

import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    from qgis.core import QgsApplication, QgsVectorLayer

    app = QgsApplication([], False)
    app.initQgis()
    from rpcblock.algorithms.styles import points_renderer
    layer = QgsVectorLayer("PointZ?crs=EPSG:4326&field=role:string&field=dx_m:double"
                           "&field=dy_m:double", "points", "memory")
    layer.setRenderer(points_renderer(500.0))
    path = os.path.join(ROOT, "styles", "adjusted_points.qml")
    msg, ok = layer.saveNamedStyle(path)
    print(path if ok else f"failed: {msg}")


if __name__ == "__main__":
    main()
