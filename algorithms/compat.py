"""Enum and type names that moved between QGIS 3.22 and QGIS 4.

Every name is looked up in its newer home first (``Qgis.*`` scoped enums,
QMetaType) and in its 3.22 home otherwise, so one code base loads on QGIS 3.22
(Qt5) and QGIS 4 (Qt6).
"""

from qgis.core import (Qgis, QgsProcessing, QgsProcessingParameterField,
                       QgsProcessingParameterNumber, QgsWkbTypes)


def _pick(new_owner, new_enum, member, old):
    owner = getattr(new_owner, new_enum, None)
    value = getattr(owner, member, None) if owner is not None else None
    return old() if value is None else value


SOURCE_RASTER = _pick(Qgis, "ProcessingSourceType", "Raster",
                      lambda: QgsProcessing.SourceType.TypeRaster)
SOURCE_FILE = _pick(Qgis, "ProcessingSourceType", "File",
                    lambda: QgsProcessing.SourceType.TypeFile)
SOURCE_VECTOR_ANY = _pick(Qgis, "ProcessingSourceType", "Vector",
                          lambda: QgsProcessing.SourceType.TypeVector)
SOURCE_VECTOR_POINT = _pick(Qgis, "ProcessingSourceType", "VectorPoint",
                            lambda: QgsProcessing.SourceType.TypeVectorPoint)
NUMBER_DOUBLE = _pick(Qgis, "ProcessingNumberParameterType", "Double",
                      lambda: QgsProcessingParameterNumber.Type.Double)
NUMBER_INTEGER = _pick(Qgis, "ProcessingNumberParameterType", "Integer",
                       lambda: QgsProcessingParameterNumber.Type.Integer)
FIELD_ANY = _pick(Qgis, "ProcessingFieldParameterDataType", "Any",
                  lambda: QgsProcessingParameterField.DataType.Any)
FIELD_NUMERIC = _pick(Qgis, "ProcessingFieldParameterDataType", "Numeric",
                      lambda: QgsProcessingParameterField.DataType.Numeric)
WKB_POINTZ = _pick(Qgis, "WkbType", "PointZ", lambda: QgsWkbTypes.Type.PointZ)
REQUEST_NO_GEOMETRY = _pick(Qgis, "FeatureRequestFlag", "NoGeometry",
                            lambda: __import__("qgis.core", fromlist=["QgsFeatureRequest"])
                            .QgsFeatureRequest.Flag.NoGeometry)
WKB_NOGEOMETRY = _pick(Qgis, "WkbType", "NoGeometry", lambda: QgsWkbTypes.Type.NoGeometry)
WKB_LINESTRING = _pick(Qgis, "WkbType", "LineString", lambda: QgsWkbTypes.Type.LineString)
FLAG_ADVANCED = _pick(Qgis, "ProcessingParameterFlag", "Advanced",
                      lambda: __import__("qgis.core", fromlist=["QgsProcessingParameterDefinition"])
                      .QgsProcessingParameterDefinition.Flag.FlagAdvanced)
FLAG_OPTIONAL = _pick(Qgis, "ProcessingParameterFlag", "Optional",
                      lambda: __import__("qgis.core", fromlist=["QgsProcessingParameterDefinition"])
                      .QgsProcessingParameterDefinition.Flag.FlagOptional)
ALG_NO_THREADING = _pick(Qgis, "ProcessingAlgorithmFlag", "NoThreading",
                        lambda: __import__("qgis.core", fromlist=["QgsProcessingAlgorithm"])
                        .QgsProcessingAlgorithm.Flag.FlagNoThreading)

FILE_FOLDER = _pick(Qgis, "ProcessingFileParameterBehavior", "Folder",
                    lambda: __import__("qgis.core", fromlist=["QgsProcessingParameterFile"])
                    .QgsProcessingParameterFile.Behavior.Folder)
FILE_BEHAVIOR_FILE = _pick(Qgis, "ProcessingFileParameterBehavior", "File",
                           lambda: __import__("qgis.core",
                                              fromlist=["QgsProcessingParameterFile"])
                           .QgsProcessingParameterFile.Behavior.File)

if Qgis.versionInt() >= 33800:
    from qgis.PyQt.QtCore import QMetaType

    FIELD_STRING = QMetaType.Type.QString
    FIELD_DOUBLE = QMetaType.Type.Double
    FIELD_INT = QMetaType.Type.Int
else:
    from qgis.PyQt.QtCore import QVariant

    FIELD_STRING = QVariant.Type.String
    FIELD_DOUBLE = QVariant.Type.Double
    FIELD_INT = QVariant.Type.Int
