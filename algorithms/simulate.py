"""rpcblock:simulateblock — write a simulated block (images with RPCs, DEMs,
GCPs, check points, measurements and truth) to a folder."""

import json

from qgis.core import (QgsProcessingException, QgsProcessingOutputFile,
                       QgsProcessingParameterBoolean,
                       QgsProcessingOutputNumber,
                       QgsProcessingParameterEnum,
                       QgsProcessingParameterFolderDestination, QgsProcessingParameterNumber,
                       QgsProcessingParameterString)

from ..core.errors import SettingsError
from ..core.simulate.block import PRESETS, generate, subset
from ..core.simulate.overrides import with_overrides
from ..core.simulate.output import write_block
from .base import RpcBlockAlgorithm
from .compat import FLAG_ADVANCED, NUMBER_INTEGER
from .corecall import progress_callback, run_core

PRESET_NAMES = ["TH-1-like", "ZY-3-like"]
DEM_NAMES = ["fine", "srtm_like", "aster_like"]
DEM_LABELS = ["fine (1/3\")", "SRTM-like (3\")", "ASTER-like (1\")"]
CAMERAS = ["FWD", "NAD", "BWD"]


class SimulateBlockAlgorithm(RpcBlockAlgorithm):
    NAME = "simulateblock"
    GROUP_ID = "simulation"
    PRESET = "PRESET"
    CAMERAS = "CAMERAS"
    SEED = "SEED"
    DEMS = "DEMS"
    OVERRIDES = "OVERRIDES"
    OUTPUT_FOLDER = "OUTPUT_FOLDER"
    RENDER = "RENDER"
    SUMMARY = "SUMMARY"
    N_IMAGES = "N_IMAGES"
    N_MEASUREMENTS = "N_MEASUREMENTS"

    def displayName(self):  # noqa: N802 (QGIS API)
        return self.tr("Simulate an image block")

    def tags(self):
        return self.tr("simulation,three-line camera,zy-3,th-1,planning,rpc,dem").split(",")

    def shortHelpString(self):  # noqa: N802 (QGIS API)
        return self.tr(
            "Simulates a block of pushbroom satellite images on a circular orbit over a seeded "
            "terrain: vendor RPCs fitted to a camera with attitude and ephemeris errors, reference "
            "DEMs with chosen errors (fine 1/3\", SRTM-like 3\", ASTER-like 1\"), GCPs and tie "
            "points measured with image noise, and the truth.\n\n"
            "Presets: TH-1-like (plain, two passes on two dates, two scenes each, cameras at "
            "±25°, 5 m GSD, biases of a few metres, 26 surveyed points, 32 tie points) and "
            "ZY-3-like (mountains, one track, three scenes, ±22°, 2.1/3.5 m GSD, biases of tens "
            "of metres, 52 surveyed points, 25 tie points). Choose cameras to make a "
            "weak-convergence block (nadir only). Any other field of the block specification can "
            "be overridden with a JSON object, e.g. {\"relief\": 300, \"n_tp\": 100}; cameras, "
            "passes and dems as lists of objects, e.g. {\"passes\": [{\"name\": \"P1\", "
            "\"cross_offset\": -9000}]} (cameras: name, tilt in degrees, gsd in metres, width "
            "in pixels; passes: name, cross_offset and look_offset in metres). Cameras or DEMs "
            "given there replace the Cameras and DEMs choices.\n\n"
            "Output folder: images/*.vrt (RPC-only images), dems/*.tif (metres above the WGS84 "
            "ellipsoid), measurements.csv (pixels, centre of first pixel = (0, 0)), gcps.gpkg, "
            "checkpoints.gpkg, surveyed.gpkg, truth.gpkg and block.json (fit and error figures). "
            "With rendered pixels the images are images/*.tif, and truth/*.tif holds the ground "
            "point of every pixel (longitude, latitude at nodes every 16 pixels, bilinear in "
            "between) to score matches against.")

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS API)
        self.addParameter(QgsProcessingParameterEnum(
            self.PRESET, self.tr("Preset"), options=PRESET_NAMES, defaultValue=0))
        self.addParameter(QgsProcessingParameterEnum(
            self.CAMERAS, self.tr("Cameras"), options=[self.tr("Forward"), self.tr("Nadir"),
                                                       self.tr("Backward")],
            allowMultiple=True, defaultValue=[0, 1, 2]))
        dems = QgsProcessingParameterEnum(
            self.DEMS, self.tr("Reference DEMs to write"), options=DEM_LABELS, allowMultiple=True,
            defaultValue=[0, 1, 2], optional=True)
        # Check boxes, so that the dialog shows which are chosen (a combo box
        # says only "3 options selected").
        for p in (self.parameterDefinition(self.CAMERAS), dems):
            p.setMetadata({"widget_wrapper": {"useCheckBoxes": True, "columns": 3}})
        dems.setHelp(self.tr("fine: 1/3\" (~10 m) grid, 0.5 m noise; SRTM-like: 3\" (~90 m), "
                             "bias, tilt and 3.5 m correlated noise; ASTER-like: 1\" (~30 m), "
                             "6 m noise. All heights above the WGS84 ellipsoid."))
        self.addParameter(dems)
        seed = QgsProcessingParameterNumber(self.SEED, self.tr("Random seed (empty: preset's)"),
                                            type=NUMBER_INTEGER, optional=True)
        seed.setFlags(seed.flags() | FLAG_ADVANCED)
        self.addParameter(seed)
        ov = QgsProcessingParameterString(
            self.OVERRIDES, self.tr("Overrides of the block specification (JSON object)"),
            optional=True)
        ov.setFlags(ov.flags() | FLAG_ADVANCED)
        self.addParameter(ov)
        self.addParameter(QgsProcessingParameterBoolean(
            self.RENDER, self.tr("Render the images' pixels (slower)"), defaultValue=False))
        self.addParameter(QgsProcessingParameterFolderDestination(
            self.OUTPUT_FOLDER, self.tr("Output folder")))
        self.addOutput(QgsProcessingOutputFile(self.SUMMARY, self.tr("Block summary (JSON)")))
        self.addOutput(QgsProcessingOutputNumber(self.N_IMAGES, self.tr("Images")))
        self.addOutput(QgsProcessingOutputNumber(self.N_MEASUREMENTS, self.tr("Measurements")))

    def process(self, parameters, context, feedback):
        from dataclasses import replace

        preset = PRESET_NAMES[self.parameterAsEnum(parameters, self.PRESET, context)]
        spec = PRESETS[preset]()
        if parameters.get(self.SEED) not in (None, ""):
            spec = replace(spec, seed=self.parameterAsInt(parameters, self.SEED, context))
        text = self.parameterAsString(parameters, self.OVERRIDES, context).strip()
        overrides = {}
        if text:
            try:
                overrides = json.loads(text)
            except ValueError as exc:
                raise QgsProcessingException(f"OVERRIDES is not valid JSON: {exc}") from None
            try:
                spec = with_overrides(spec, overrides)
            except SettingsError as exc:
                raise QgsProcessingException(f"OVERRIDES: {exc}") from None
        if "cameras" in overrides:
            cams = [c.name for c in spec.cameras]
            feedback.pushInfo(self.tr("The cameras of OVERRIDES are simulated ({}); the Cameras "
                                      "parameter is not used.").format(", ".join(cams)))
        else:
            cams = [CAMERAS[i] for i in self.parameterAsEnums(parameters, self.CAMERAS,
                                                                context)]
        if not cams:
            raise QgsProcessingException("Choose at least one camera.")
        folder = self.parameterAsString(parameters, self.OUTPUT_FOLDER, context)
        if "dems" in overrides:
            wanted = [d.name for d in spec.dems]
            feedback.pushInfo(self.tr("The DEMs of OVERRIDES are written ({}); the DEMs "
                                      "parameter is not used.").format(", ".join(wanted)))
        else:
            wanted = [DEM_NAMES[i] for i in self.parameterAsEnums(parameters, self.DEMS,
                                                                    context)]
        spec = replace(spec, dems=tuple(d for d in spec.dems if d.name in wanted))
        feedback.pushInfo(self.tr("Simulating the {} block").format(preset))
        block = run_core(generate, spec, with_dems=bool(wanted),
                         progress=progress_callback(feedback, 0, 80))
        if set(cams) != {c.name for c in spec.cameras}:
            block = subset(block, cameras=cams)
        paths = run_core(write_block, block, folder,
                         self.parameterAsBool(parameters, self.RENDER, context))
        for im in block.images:
            feedback.pushInfo(self.tr("{}: RPC fit error {:.2e} px (max)").format(
                im.image_id, im.fit_max_error))
        feedback.setProgress(100)
        return {self.OUTPUT_FOLDER: folder, self.SUMMARY: paths["summary"],
                self.N_IMAGES: len(block.images), self.N_MEASUREMENTS: len(block.measurements)}
