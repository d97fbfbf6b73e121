"""Processing algorithms of rpcblock: thin translators between QGIS layers and
parameters and the numerical core."""


def all_algorithms():
    """A new instance of every algorithm the provider offers."""
    from .angles import IntersectionAnglesAlgorithm
    from .exportrpc import ExportRpcAlgorithm
    from .geoposition import GeopositionAlgorithm
    from .importmeasurements import ImportMeasurementsAlgorithm
    from .matchtiepoints import MatchTiePointsAlgorithm
    from .methods import AdaptiveAlgorithm, BundleAlgorithm, L1Algorithm, PlanarAlgorithm
    from .orthorectify import OrthorectifyAlgorithm
    from .raytrace import RayTraceAlgorithm
    from .referencegcps import ReferenceGcpsAlgorithm
    from .rpcraster import RpcRasterAlgorithm
    from .simulate import SimulateBlockAlgorithm

    return [RayTraceAlgorithm(), SimulateBlockAlgorithm(), IntersectionAnglesAlgorithm(),
            GeopositionAlgorithm(), AdaptiveAlgorithm(), PlanarAlgorithm(), L1Algorithm(), BundleAlgorithm(),
            ExportRpcAlgorithm(), OrthorectifyAlgorithm(), ImportMeasurementsAlgorithm(),
            RpcRasterAlgorithm(), MatchTiePointsAlgorithm(), ReferenceGcpsAlgorithm()]
