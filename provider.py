"""The rpcblock Processing provider."""

import configparser
import os

from qgis.core import QgsProcessingModelAlgorithm, QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

PROVIDER_ID = "rpcblock"
PLUGIN_DIR = os.path.dirname(os.path.abspath(__file__))
#: Metadata key of a shipped model's file input that is a single raster
#: (scripts/build_model.py says why it is declared a file).
RASTER_FILE_INPUT = "rpcblock_raster_file"


def plugin_version() -> str:
    """The version written once, in metadata.txt."""
    parser = configparser.ConfigParser(interpolation=None)
    parser.read(os.path.join(PLUGIN_DIR, "metadata.txt"), encoding="utf-8")
    return parser.get("general", "version", fallback="unknown")


class ShippedModel(QgsProcessingModelAlgorithm):
    """A model file of the plugin, listed under the id ``rpcblock:<file name>``.

    Its child algorithms are rpcblock's own, which the registry knows only
    once the provider is registered: the provider reloads the file then
    (``reload``), and every instance QGIS creates to run or edit the model is
    read afresh from the file (``createInstance``), keeping the id."""

    def __init__(self, model_id, path=None):
        super().__init__()
        self._model_id = model_id
        self._path = path

    def name(self):
        return self._model_id

    def reload(self):
        if not (self._path and self.fromFile(self._path)):
            return False
        self._declare_raster_files()
        return True

    def _declare_raster_files(self):
        """The model's raster inputs as the algorithms declare theirs
        (``params.RasterFile``, ``params.RasterFiles``): rasters given by
        path are not opened as layers to be checked. The file's single
        rasters are file inputs marked ``RASTER_FILE_INPUT``, raster layers
        here. The definitions are replaced in their order, so the dialog's
        order stays."""
        from .algorithms.compat import SOURCE_RASTER
        from .algorithms.params import RasterFile, RasterFiles, with_settings_of

        # Clones: each update deletes the definition it replaces.
        for definition in [d.clone() for d in self.parameterDefinitions() if not d.isDestination()]:
            if definition.type() == "raster" or (
                    definition.type() == "file" and definition.metadata().get(RASTER_FILE_INPUT)):
                replacement = RasterFile(definition.name(), definition.description(),
                                         definition.defaultValue())
            elif definition.type() == "multilayer" and \
                    definition.layerType() == SOURCE_RASTER:
                replacement = RasterFiles(definition.name(), definition.description(),
                                          definition.layerType(), definition.defaultValue())
                replacement.setMinimumNumberInputs(definition.minimumNumberInputs())
            else:
                self.updateModelParameter(definition)
                continue
            self.updateModelParameter(with_settings_of(definition, replacement))
        self.updateDestinationParameters()

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802 (QGIS API)
        from .algorithms.inputs import stand_in_layers

        stand_in_layers(self, parameters, context)
        return super().processAlgorithm(parameters, context, feedback)

    def groupId(self):  # noqa: N802 (QGIS API)
        # The toolbox groups by id: the same as the algorithms' main group
        # (a model file keeps only the group's name).
        return "adjustment"

    def createInstance(self):  # noqa: N802 (QGIS API)
        from .algorithms.compat import FLAG_OPTIONAL
        from .algorithms.layers import preselect_measurement_layer

        model = ShippedModel(self._model_id, self._path)
        model.reload()
        table = model.parameterDefinition("MEASUREMENTS")
        if table is not None and not table.flags() & FLAG_OPTIONAL:
            preselect_measurement_layer(table)
        return model

    def displayName(self):  # noqa: N802 (QGIS API)
        return super().name()

    def flags(self):
        """QGIS 3.22 marks every model as needing the main thread, so a run
        from the dialog froze the desktop until it ended. A model whose child
        algorithms all run in a background thread runs there too, as models
        do on newer QGIS, which no longer sets the flag."""
        from .algorithms.compat import ALG_NO_THREADING

        flags = super().flags()
        if not flags & ALG_NO_THREADING:
            return flags
        children = [self.childAlgorithm(cid).algorithm() for cid in self.childAlgorithms()]
        if any(alg is None or alg.flags() & ALG_NO_THREADING for alg in children):
            return flags
        return flags & ~ALG_NO_THREADING


class RpcBlockProvider(QgsProcessingProvider):
    """Provider id ``rpcblock``, display name "RPC Block Adjustment"."""

    def id(self):
        return PROVIDER_ID

    def name(self):
        return self.tr("RPC Block Adjustment")

    def longName(self):  # noqa: N802 (QGIS API)
        return self.tr("RPC Block Adjustment") + " " + plugin_version()

    def versionInfo(self):  # noqa: N802 (QGIS API)
        return plugin_version()

    def icon(self):
        return QIcon(os.path.join(PLUGIN_DIR, "icons", "rpcblock.svg"))

    def loadAlgorithms(self):  # noqa: N802 (QGIS API)
        from .algorithms import all_algorithms

        for alg in all_algorithms():
            self.addAlgorithm(alg)
        # Models shipped in models/ appear in the toolbox like the algorithms,
        # with a stable lowercase id: the file's base name.
        # The Python objects are kept: their overrides must outlive this call.
        self._models = []
        folder = os.path.join(PLUGIN_DIR, "models")
        for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
            if name.endswith(".model3"):
                model = ShippedModel(os.path.splitext(name)[0], os.path.join(folder, name))
                if model.reload():
                    self._models.append(model)
                    self.addAlgorithm(model)
        if not getattr(self, "_watching", False):
            from qgis.core import QgsApplication
            QgsApplication.processingRegistry().providerAdded.connect(self._attach_models)
            self._watching = True

    def _attach_models(self, provider_id):
        """Read the models again once this provider is registered: their child
        algorithms (rpcblock's) can be found from then on."""
        if provider_id == self.id():
            for model in getattr(self, "_models", []):
                model.reload()
