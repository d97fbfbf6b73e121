"""The provider and its algorithms load and describe themselves."""

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_provider_identity(provider):
    assert provider.id() == "rpcblock"
    assert provider.name() == "RPC Block Adjustment"
    assert provider.versionInfo() and provider.versionInfo() in provider.longName()
    ids = {a.id() for a in provider.algorithms()}
    assert "rpcblock:raytrace" in ids


def test_algorithms_have_help_and_stable_lowercase_ids(provider):
    for alg in provider.algorithms():
        assert alg.name() == alg.name().lower() and " " not in alg.name()
        assert alg.shortHelpString().strip()
        assert alg.group() and alg.groupId()
        for p in alg.parameterDefinitions():
            name = p.name().split(":")[-1]       # model outputs: child id:NAME
            assert name == name.upper(), (alg.id(), p.name())


def test_every_algorithm_opens_its_shipped_help_page_and_the_page_is_current(provider):
    """The dialog's Help button opens help/<name>.html; the page is what
    scripts/build_help.py writes from the algorithm now (a stale page
    fails). Help text is read as HTML: no angle brackets, and it speaks of
    parameters by their labels, not their script ids."""
    import re

    from qgis.PyQt.QtCore import QUrl
    from rpcblock.algorithms.helppages import help_html
    for alg in provider.algorithms():
        if alg.id().startswith("rpcblock:") and hasattr(alg, "NAME"):
            path = QUrl(alg.helpUrl()).toLocalFile()
            assert os.path.isfile(path), (alg.id(), alg.helpUrl())
            with open(path, encoding="utf-8") as f:
                assert f.read() == help_html(alg), (
                    f"{path} is out of date: run scripts/build_help.py")
            text = alg.shortHelpString()
            assert not re.search(r"<[A-Za-z/]", text), alg.id()
            ids = {p.name() for p in alg.parameterDefinitions()} | \
                {o.name() for o in alg.outputDefinitions()}
            used = sorted(i for i in ids if i != "DEM" and re.search(rf"\b{i}\b", text))
            assert not used, (alg.id(), used)


def test_plugin_entry_point_registers_provider(qgis_app, qgis_processing):
    import importlib

    from qgis.core import QgsApplication

    pkg = importlib.import_module("rpcblock")
    plugin = pkg.classFactory(None)
    plugin.initProcessing()  # idempotent: the provider may already be there
    assert QgsApplication.processingRegistry().providerById("rpcblock") is not None


def test_qt_only_through_qgis_pyqt_and_core_without_qgis():
    """Qt6 readiness: no direct PyQt5/PyQt6 import anywhere; core never imports qgis."""
    for folder, _, files in os.walk(ROOT):
        if any(part in folder for part in (".venv", ".git", "__pycache__")):
            continue
        for name in files:
            if not name.endswith(".py"):
                continue
            path = os.path.join(folder, name)
            tree = ast.parse(open(path, encoding="utf-8").read())
            for node in ast.walk(tree):
                mods = []
                if isinstance(node, ast.Import):
                    mods = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module:
                    mods = [node.module]
                for mod in mods:
                    assert not mod.startswith(("PyQt5", "PyQt6", "sip")), (path, mod)
                    if os.sep + "core" + os.sep in path and "tests" not in path:
                        assert not mod.startswith("qgis"), (path, mod)


def test_metadata_declares_processing_and_qt6():
    import configparser
    cp = configparser.ConfigParser()
    cp.read(os.path.join(ROOT, "metadata.txt"))
    g = cp["general"]
    assert g["hasProcessingProvider"] == "yes"
    assert g["qgisMinimumVersion"] == "3.22"
    assert g["supportsQt6"].lower() in ("yes", "true")
    # The plugin manager turns homepage, tracker, repository and email into
    # links; the project has no public host yet, so it gives none rather
    # than links to hosts that cannot exist, and says where help is.
    from urllib.parse import urlparse
    for key in ("homepage", "tracker", "repository"):
        if key in g:
            host = urlparse(g[key]).hostname or ""
            assert g[key].startswith("https://") and "." in host, (key, g[key])
            assert not host.endswith((".invalid", ".example", ".test", ".localhost")), key
    assert not g.get("email", "").endswith((".invalid", ".example", ".test"))
    assert "Help button" in g["about"]


def test_shipped_models_are_valid_in_the_designer_and_keep_their_ids(provider):
    """What the designer's Validate checks, with the child algorithms found
    (the provider reloads its models once it is registered), an id that
    survives createInstance (the "Recently used" list), labelled outputs
    and the inputs in the order of the work."""
    from qgis.core import QgsApplication
    registry = QgsApplication.processingRegistry()
    for model_id, first, children in (
            ("rpcblock_workflow", ["IMAGES", "MEASUREMENTS"],
             {"geoposition", "exportrpc", "orthorectify"}),
            ("rpcblock_matched_workflow", ["IMAGES", "POINTS_PER_PAIR"],
             {"matchtiepoints", "merge", "geoposition", "exportrpc", "orthorectify"}),
            ("rpcblock_reference_workflow", ["IMAGES", "REFERENCE"],
             {"matchtiepoints", "referencegcps", "geoposition", "exportrpc", "orthorectify"})):
        model = registry.algorithmById(f"rpcblock:{model_id}")
        assert model is not None, model_id
        ok, errors = model.validate()
        assert ok, (model_id, errors)
        assert set(model.childAlgorithms()) == children
        assert all(c.algorithm() is not None for c in model.childAlgorithms().values())
        assert model.create().id() == f"rpcblock:{model_id}"
        names = [d.name() for d in model.parameterDefinitions()]
        assert names[:2] == first, names
        outputs = model.destinationParameterDefinitions()
        assert len(outputs) >= 6 and all(o.description() for o in outputs), \
            [(o.name(), o.description()) for o in outputs]


def test_shipped_models_check_and_log_rasters_given_by_path_without_layers(provider,
                                                                           nadir_block):
    """A model's raster inputs given by path are checked and logged without
    a layer of the file (a layer computes statistics that GDAL writes beside
    the file or into a VRT): the log's literal is QGIS's own, and no images
    are judged as QGIS's own parameter judges them."""
    from qgis.core import (QgsApplication, QgsProcessingContext,
                           QgsProcessingParameterMultipleLayers)
    from rpcblock.algorithms.compat import SOURCE_RASTER
    images, dem = nadir_block["images"], nadir_block["dem"]
    qgis_literal = QgsProcessingParameterMultipleLayers(
        "IMAGES", layerType=SOURCE_RASTER).valueAsPythonString(images, QgsProcessingContext())
    for model_id in ("rpcblock_workflow", "rpcblock_matched_workflow",
                     "rpcblock_reference_workflow"):
        model = QgsApplication.processingRegistry().createAlgorithmById(f"rpcblock:{model_id}")
        context = QgsProcessingContext()
        rasters = [d for d in model.parameterDefinitions() if d.type() in ("raster", "multilayer")]
        assert {d.name() for d in rasters} >= {"IMAGES", "DEM"}, model_id
        for d in rasters:
            value = images if d.type() == "multilayer" else dem
            assert d.checkValueIsAcceptable(value, context), (model_id, d.name())
            assert d.clone().checkValueIsAcceptable(value, context), (model_id, d.name())
        images_definition = model.parameterDefinition("IMAGES")
        assert images_definition.valueAsPythonString(images, context) == qgis_literal
        assert context.temporaryLayerStore().count() == 0, model_id
        for empty in (None, []):
            assert images_definition.checkValueIsAcceptable(empty, context) == \
                QgsProcessingParameterMultipleLayers("IMAGES", layerType=SOURCE_RASTER) \
                .checkValueIsAcceptable(empty, context), (model_id, empty)


def test_shipped_models_run_in_the_background_unless_a_child_cannot(provider):
    """QGIS 3.22 marks every model as needing the desktop's thread, which
    froze the desktop for the whole run; the shipped models run in a
    background task, as their children do, while a child that needs the
    main thread leaves QGIS's own flags as they are (newer QGIS no longer
    sets the flag on models at all). The desktop run itself is
    tests/desktop."""
    from qgis.core import (QgsApplication, QgsProcessingModelAlgorithm,
                           QgsProcessingModelChildAlgorithm)
    from rpcblock.algorithms.compat import ALG_NO_THREADING
    from rpcblock.provider import ShippedModel

    registry = QgsApplication.processingRegistry()
    for model_id in ("rpcblock_workflow", "rpcblock_matched_workflow",
                     "rpcblock_reference_workflow"):
        model = registry.algorithmById(f"rpcblock:{model_id}").create()
        assert not model.flags() & ALG_NO_THREADING, model_id
        assert int(model.flags() | ALG_NO_THREADING) == \
            int(QgsProcessingModelAlgorithm.flags(model) | ALG_NO_THREADING)
    assert registry.algorithmById("native:createspatialindex").flags() & ALG_NO_THREADING
    model = registry.algorithmById("rpcblock:rpcblock_workflow").create()
    assert isinstance(model, ShippedModel)
    child = QgsProcessingModelChildAlgorithm("native:createspatialindex")
    child.setChildId("index")
    model.addChildAlgorithm(child)
    assert int(model.flags()) == int(QgsProcessingModelAlgorithm.flags(model))


def test_the_main_group_holds_geoposition_and_the_models(provider):
    """The toolbox lists the end-to-end algorithm and the models in
    "Block adjustment", the single methods in a group of their own."""
    main = sorted(a.id() for a in provider.algorithms() if a.groupId() == "adjustment")
    assert main == ["rpcblock:geoposition", "rpcblock:rpcblock_matched_workflow",
                    "rpcblock:rpcblock_reference_workflow", "rpcblock:rpcblock_workflow"], main
    steps = {a.name() for a in provider.algorithms() if a.groupId() == "steps"}
    assert steps == {"planaradjustment", "l1refinement", "bundleadjustment",
                     "adaptiveadjustment"}


def test_searching_the_toolbox_for_rpc_lists_geoposition_first(provider):
    """The toolbox's own filter, as a user types "rpc" in its search box:
    rpcblock's first match is the end-to-end algorithm (it was the bundle
    adjustment while the single methods shared its group)."""
    from qgis.core import QgsApplication
    from qgis.gui import QgsProcessingToolboxProxyModel
    from qgis.PyQt.QtCore import QModelIndex

    toolbox = QgsProcessingToolboxProxyModel(None, QgsApplication.processingRegistry())
    toolbox.setFilterString("rpc")
    found = []

    def walk(parent):
        for row in range(toolbox.rowCount(parent)):
            index = toolbox.index(row, 0, parent)
            alg = toolbox.toolboxModel().algorithmForIndex(toolbox.mapToSource(index))
            if alg is not None and alg.provider().id() == "rpcblock":
                found.append(alg.id())
            walk(index)
    walk(QModelIndex())
    assert found[0] == "rpcblock:geoposition", found
    assert "rpcblock:bundleadjustment" in found[3:], found


def test_single_method_algorithms_show_only_their_own_options(provider):
    names = {a.name(): {d.name() for d in a.parameterDefinitions()}
             for a in provider.algorithms()}
    assert "MIN_ANGLE" not in names["planaradjustment"] | names["adaptiveadjustment"]
    assert "MIN_ANGLE" in names["bundleadjustment"] and "MIN_ANGLE" in names["geoposition"]
    for alg in ("planaradjustment", "bundleadjustment", "adaptiveadjustment"):
        assert not {"L1_BOUND_PLANE", "L1_POLISH"} & names[alg], alg
    assert {"ROBUST", "DEM_CORRECTION", "DEM_CLUSTER"} <= names["adaptiveadjustment"]
    assert not {"ROBUST", "DEM_CORRECTION", "DEM_CLUSTER"} & names["planaradjustment"]
    assert not {"DEM_CLUSTER"} & (names["bundleadjustment"] | names["l1refinement"])
    assert "L1_BOUND_PLANE" in names["l1refinement"]


def test_each_adjustment_shows_the_options_of_its_methods_from_the_table(provider):
    """The options of a method are declared once (METHOD_OPTIONS): a
    single-method algorithm has no METHOD and exactly its method's options;
    geoposition has METHOD and every method's, method after method."""
    from rpcblock.algorithms.adjustment_params import ALL_METHODS, METHOD_OPTIONS
    every = {key for keys in METHOD_OPTIONS.values() for key in keys}
    for name, methods in (("geoposition", ALL_METHODS), ("planaradjustment", (0,)),
                          ("l1refinement", (1,)), ("bundleadjustment", (2,)),
                          ("adaptiveadjustment", (3,))):
        names = [d.name() for d in provider.algorithm(name).parameterDefinitions()]
        assert ("METHOD" in names) == (len(methods) > 1), name
        shown = [n for n in names if n in every]
        assert shown == [key for m in methods for key in METHOD_OPTIONS[m]], (name, shown)


def test_the_dem_cluster_distance_reaches_the_adaptive_method(provider):
    """DEM_CLUSTER (metres) defaults to the core's distance and is passed on."""
    from qgis.core import QgsProcessingContext
    from rpcblock.algorithms.adjustment_inputs import adaptive_settings
    from rpcblock.core.adjust.adaptive import AdaptiveSettings
    alg = [a for a in provider.algorithms() if a.name() == "adaptiveadjustment"][0]
    ctx = QgsProcessingContext()
    default = alg.parameterDefinition("DEM_CLUSTER").defaultValue()
    assert default == AdaptiveSettings().dem_cluster == 2000.0
    assert adaptive_settings(alg, {"DEM_CLUSTER": 750.0}, ctx).dem_cluster == 750.0
    assert adaptive_settings(alg, {}, ctx).dem_cluster == 2000.0


def test_each_method_reads_the_iteration_alike_and_a_bad_value_stops_the_run(provider):
    """MAX_ITERATIONS, TOL_PLANE and TOL_HEIGHT reach every method's
    iteration (the bundle adjustment's height threshold too), the choices
    arrive as enums, and a value the core refuses (a zero trust region,
    which the dialog's minimum of 0 lets through) is a Processing error
    naming the field."""
    from qgis.core import QgsProcessingContext, QgsProcessingException
    from rpcblock.algorithms.adjustment_inputs import (adaptive_settings, bundle_settings,
                                                       l1_settings)
    from rpcblock.core.adjust.adaptive import Robust
    from rpcblock.core.adjust.dem_correction import DemCorrectionMode
    algs = {a.name(): a for a in provider.algorithms()}
    ctx = QgsProcessingContext()
    given = {"MAX_ITERATIONS": 7, "TOL_PLANE": 0.02, "TOL_HEIGHT": 0.05}
    for name, read in (("bundleadjustment", bundle_settings),
                       ("adaptiveadjustment", adaptive_settings), ("l1refinement", l1_settings)):
        it = read(algs[name], given, ctx).iteration
        assert (it.max_iterations, it.tol_plane, it.tol_height) == (7, 0.02, 0.05), name
    a = adaptive_settings(algs["adaptiveadjustment"], {"ROBUST": 1, "DEM_CORRECTION": 1}, ctx)
    assert (a.robust, a.dem_correction) == (Robust.L1, DemCorrectionMode.JOINT)
    with pytest.raises(QgsProcessingException, match=(
            r"^L1Settings\.bound_plane must be a positive finite number, not 0\.0\.$")):
        l1_settings(algs["l1refinement"], {"L1_BOUND_PLANE": 0.0}, ctx)


def test_needed_columns_are_mandatory_and_may_be_left_out_for_their_default(provider):
    """The measurement columns are not "[optional]" in the dialog, yet a
    script that leaves them out gets their default names, on QGIS 3.22 too,
    where a mandatory field parameter refuses a missing value by itself."""
    from qgis.core import QgsProcessingContext, QgsProcessingParameterDefinition

    optional = QgsProcessingParameterDefinition.FlagOptional \
        if hasattr(QgsProcessingParameterDefinition, "FlagOptional") else None
    if optional is None:
        from qgis.core import Qgis
        optional = Qgis.ProcessingParameterFlag.Optional
    context = QgsProcessingContext()
    keys = ("POINT_ID_FIELD", "IMAGE_ID_FIELD", "SAMPLE_FIELD", "LINE_FIELD")
    for alg in provider.algorithms():
        defs = {d.name(): d for d in alg.parameterDefinitions()}
        if "MEASUREMENTS" not in defs or alg.name().endswith("workflow"):
            continue
        for key in keys:
            d = defs[key]
            assert not d.flags() & optional, (alg.id(), key)
            assert d.defaultValue(), (alg.id(), key)
            for candidate in (d, d.clone()):
                assert candidate.checkValueIsAcceptable(None, context), (alg.id(), key)
                assert candidate.checkValueIsAcceptable("my_column", context)
                assert not candidate.flags() & optional
    # The GCP and check point columns stay optional: their layers are.
    geo = {d.name(): d for d in provider.algorithm("geoposition").parameterDefinitions()}
    assert geo["GCP_ID_FIELD"].flags() & optional


def test_dialogs_start_on_the_projects_measurement_table_scripts_are_unchanged(provider):
    """A layer of the project with image_id, sample and line columns (any
    case) becomes the dialog's starting value of MEASUREMENTS, the active
    layer first, else the topmost; a script still has to give the table."""
    from qgis.core import QgsProcessingContext, QgsProject, QgsVectorLayer

    project = QgsProject.instance()
    layers = [QgsVectorLayer(uri, name, "memory") for uri, name in (
        ("Point?field=point_id:string&field=height:double", "checkpoints"),
        ("None?field=point_id:string&field=IMAGE_ID:string&field=Sample:double"
         "&field=line:double", "measurements"),
        ("None?field=point_id:string&field=image_id:string&field=sample:double", "no_line"))]
    try:
        project.addMapLayers(layers)
        for alg_id in ("rpcblock:geoposition", "rpcblock:raytrace", "rpcblock:rpcblock_workflow"):
            alg = provider.algorithm(alg_id.split(":")[1]).create()
            table = alg.parameterDefinition("MEASUREMENTS")
            assert table.defaultValueForGui() == layers[1].id(), alg_id
            assert table.defaultValue() is None, alg_id
            assert not table.checkValueIsAcceptable(None, QgsProcessingContext()), alg_id
        project.removeMapLayer(layers[1].id())
        alg = provider.algorithm("geoposition").create()
        assert alg.parameterDefinition("MEASUREMENTS").defaultValueForGui() is None
    finally:
        project.removeAllMapLayers()


def test_the_images_are_not_optional_yet_may_come_from_a_list(provider):
    """IMAGES is not "[optional]" in the dialogs; an empty value passes its
    own check (and qgis_process's), since IMAGE_LIST may give the images,
    and the algorithm's check asks for one of the two."""
    import pytest
    from qgis.core import QgsProcessingContext, QgsProcessingException
    from rpcblock.algorithms.compat import FLAG_OPTIONAL
    from rpcblock.algorithms.inputs import image_sources
    context = QgsProcessingContext()
    for alg in provider.algorithms():
        d = alg.parameterDefinition("IMAGES")
        if d is None or alg.parameterDefinition("IMAGE_LIST") is None:
            continue
        for candidate in (d, d.clone()):
            assert not candidate.flags() & FLAG_OPTIONAL, alg.id()
            assert candidate.checkValueIsAcceptable(None, context), alg.id()
            assert candidate.checkValueIsAcceptable([], context), alg.id()
        with pytest.raises(QgsProcessingException, match="No image given.*'Images with RPCs'"):
            image_sources(alg, {}, context)


def test_geoposition_groups_its_advanced_parameters_by_method(provider):
    """QGIS has one advanced group: in it the common parameters come first,
    then each method's, unbroken, each label starting with its method."""
    from rpcblock.algorithms.compat import FLAG_ADVANCED
    labels = [d.description() for d in provider.algorithm("geoposition").parameterDefinitions()
              if d.flags() & FLAG_ADVANCED]
    methods = [next((m for m in ("L1", "Bundle", "Adaptive") if t.startswith(m + ": ")), None)
               for t in labels]
    first = methods.index("L1")
    assert None not in methods[first:] and all(m is None for m in methods[:first]), labels
    blocks = [m for k, m in enumerate(methods[first:]) if k == 0 or m != methods[first + k - 1]]
    assert blocks == ["L1", "Bundle", "Adaptive"], labels
