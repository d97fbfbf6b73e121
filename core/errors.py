"""Exception and warning types raised by the numerical core.

The Processing algorithms catch :class:`RpcBlockError` and turn it into a
``QgsProcessingException`` whose message is the exception text, so every message
here names the point, image, field or file at fault.
"""


class RpcBlockError(Exception):
    """Base class of every error the core raises on bad input or failed solves."""


class RpcError(RpcBlockError):
    """RPC metadata missing, malformed or unusable."""


class DemError(RpcBlockError):
    """DEM unreadable, in an unsupported reference, or missing a geoid grid."""


class MeasurementError(RpcBlockError):
    """Image measurements or point tables that are inconsistent or invalid."""


class ReferenceImageError(RpcBlockError):
    """A reference orthoimage that cannot be used: unreadable, without a CRS,
    all nodata, or not overlapping the images."""


class ConvergenceError(RpcBlockError):
    """An iterative computation did not converge."""


class CancelledError(RpcBlockError):
    """The user cancelled the run."""


class SettingsError(RpcBlockError, ValueError):
    """A settings value out of its range or of the wrong type; the message
    names the field and the value."""


class RpcDomainWarning(UserWarning):
    """A point lies far outside the RPC's normalised domain (extrapolation)."""
