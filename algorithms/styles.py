"""Styles of the output layers: adjusted points coloured by role, check-point
plane errors drawn as arrows with an exaggeration factor, residuals table
rows left alone (no geometry)."""

from qgis.core import (QgsArrowSymbolLayer, QgsCategorizedSymbolRenderer,
                       QgsGeometryGeneratorSymbolLayer, QgsLineSymbol, QgsMarkerSymbol,
                       QgsProcessingLayerPostProcessorInterface, QgsRendererCategory)

ROLE_STYLE = (("control", "triangle", "200,40,40", "3.2", "GCP"),
              ("reference", "triangle", "230,120,30", "2.6", "reference GCP"),
              ("check", "circle", "40,100,200", "2.4", "check point"),
              ("tie", "circle", "130,130,130", "1.4", "tie point"))


def error_arrow_expression(exaggeration: float) -> str:
    """Geometry-generator expression of a check point's plane error arrow:
    dx_m, dy_m (metres) times ``exaggeration``, in EPSG:4326 degrees."""
    e = float(exaggeration)
    return ("make_line($geometry, make_point($x + \"dx_m\" * {e} / (111320 * cos(radians($y))), "
            "$y + \"dy_m\" * {e} / 110540))").format(e=e)


def points_renderer(exaggeration: float = 500.0):
    """Categorized renderer by role; check points carry their error arrow,
    ``exaggeration`` times their plane error (None: a run without check
    points, no arrow and no scale in the legend)."""
    cats = []
    for value, shape, color, size, label in ROLE_STYLE:
        sym = QgsMarkerSymbol.createSimple({"name": shape, "color": color, "size": size,
                                            "outline_color": "40,40,40", "outline_width": "0.2"})
        if value == "check" and exaggeration is not None:
            gen = QgsGeometryGeneratorSymbolLayer.create(
                {"geometryModifier": error_arrow_expression(exaggeration), "SymbolType": "Line"})
            arrow = QgsArrowSymbolLayer.create({"arrow_width": "0.5", "head_length": "2.2",
                                                "head_thickness": "1.4", "is_curved": "0",
                                                "color": color})
            line = QgsLineSymbol()
            line.changeSymbolLayer(0, arrow)
            gen.setSubSymbol(line)
            sym.appendSymbolLayer(gen)
            # The scale in metres: each km of arrow on the map is this many
            # metres of error (short: the layer panel is narrow).
            label = f"check \u00d7{exaggeration:g}, {1000.0 / exaggeration:g} m/km"
        cats.append(QgsRendererCategory(value, sym, label))
    return QgsCategorizedSymbolRenderer("role", cats)


class PointsStyler(QgsProcessingLayerPostProcessorInterface):
    """Applies :func:`points_renderer` to the adjusted points when QGIS loads
    them after a run."""

    def __init__(self, exaggeration=500.0):
        super().__init__()
        self.exaggeration = exaggeration

    def postProcessLayer(self, layer, context, feedback):  # noqa: N802 (QGIS API)
        if layer is not None and layer.isValid():
            layer.setRenderer(points_renderer(self.exaggeration))
            layer.triggerRepaint()
