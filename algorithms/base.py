"""The base of the rpcblock algorithms: what QGIS asks of every algorithm
(names, group, icon, help page) and the frame of a run: the checks before
it (``guards``), the run in an output transaction (``outputs``), and an
unexpected fault turned into a message.

The pieces an algorithm is made of live in their own modules: parameter
groups (``params``), readers (``inputs``), checks (``guards``), sinks and
the transaction (``outputs``), core calls (``corecall``)."""

import os

from qgis.core import QgsProcessingAlgorithm, QgsProcessingException, QgsProcessingOutputHtml
from qgis.PyQt.QtGui import QIcon

from . import guards
from .i18n import tr
from .outputs import OutputTransaction, os_error
from .params import with_decimals

ICON = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                    "icons", "rpcblock.svg")

GROUPS = {"adjustment": "Block adjustment", "steps": "Block adjustment, one method",
          "tools": "Tools", "simulation": "Simulation", "tiepoints": "Tie points"}


class LastRun:
    """What the last run made from an algorithm leaves to be asked after it.

    QGIS runs a copy of an algorithm (``create()``: the dialog's, or
    ``processing.run``'s) and then asks the original, so a copy writes into
    the record of the algorithm it was made from."""

    def __init__(self):
        #: Whether it wrote an HTML output (the report).
        self.wrote_html = False


class RpcBlockAlgorithm(QgsProcessingAlgorithm):
    """Base class: subclasses set ``NAME`` and ``GROUP_ID`` (a key of
    ``GROUPS``) and implement initAlgorithm, the texts and :meth:`process`."""

    NAME = ""
    GROUP_ID = "adjustment"
    #: Folder outputs that receive <image id>.vrt and _RPC.TXT files: they
    #: must not be a folder of the input images.
    RPC_FOLDERS = ()

    def __init__(self):
        super().__init__()
        self.last_run = LastRun()
        self._run_record = self.last_run      # where this object's own runs write

    def tr(self, text):
        return tr(text)

    def createInstance(self):  # noqa: N802 (QGIS API)
        copy = type(self)()
        copy._run_record = self.last_run
        return copy

    def name(self):
        return self.NAME

    def group(self):
        return tr(GROUPS[self.GROUP_ID])

    def groupId(self):  # noqa: N802 (QGIS API)
        return self.GROUP_ID

    def icon(self):
        return QIcon(ICON)

    def helpUrl(self):  # noqa: N802 (QGIS API)
        """The shipped HTML help page (help/<name>.html), opened by the
        dialog's Help button."""
        from qgis.PyQt.QtCore import QUrl

        from .helppages import help_path
        path = help_path(self.name())
        return QUrl.fromLocalFile(path).toString() if os.path.exists(path) else ""

    def addParameter(self, parameter, createOutput=True):  # noqa: N802,N803 (QGIS API)
        """QGIS's addParameter, real numbers with a sensible number of
        decimals (``params.with_decimals``)."""
        return super().addParameter(with_decimals(parameter), createOutput)

    def add_parameters(self, parameters):
        """Add a group of parameters (``params``), in its order."""
        for parameter in parameters:
            self.addParameter(parameter)

    def hasHtmlOutputs(self):  # noqa: N802 (QGIS API)
        """True only when the last run made from this algorithm wrote an
        HTML output. QGIS's dialog asks this after every run and, for any
        algorithm that declares an HTML output (the report), says "HTML
        output has been generated" even after a failed run."""
        return self.last_run.wrote_html

    def checkParameterValues(self, parameters, context):  # noqa: N802 (QGIS API)
        """QGIS's own checks, then rpcblock's (``guards``): input files
        readable, numbers finite, every output path writable and none an
        input, before any work starts."""
        try:
            guards.check_input_files(self, parameters)
        except QgsProcessingException as exc:
            return False, str(exc)
        ok, message = super().checkParameterValues(parameters, context)
        if not ok:
            return ok, message
        try:
            guards.check_before_run(self, parameters, context, self.RPC_FOLDERS)
        except QgsProcessingException as exc:
            return False, str(exc)
        return True, ""

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802 (QGIS API)
        """Run :meth:`process` in an output transaction; an OS error (a
        full disk, a refused permission) becomes one message naming the
        path, and an unexpected exception (a bug) a Processing error that
        says what failed, whose traceback goes to the "rpcblock" tab of the
        message log, not to the user."""
        self._run_record.wrote_html = False
        transaction = OutputTransaction(self, parameters, context)
        try:
            with transaction:
                result = self.process(parameters, context, feedback)
        except QgsProcessingException as exc:
            failure = exc
        except OSError as exc:
            failure = os_error(exc, transaction.paths)
        except Exception as exc:  # noqa: BLE001 (the last line of defence)
            failure = self._fault(exc)
        else:
            html = [o.name() for o in self.outputDefinitions()
                    if isinstance(o, QgsProcessingOutputHtml)]
            self._run_record.wrote_html = any(bool((result or {}).get(n)) for n in html)
            return result
        raise failure from None

    def _fault(self, exc):
        """The Processing error of an unexpected exception, whose traceback
        is logged."""
        import traceback

        from qgis.core import Qgis, QgsMessageLog
        QgsMessageLog.logMessage(traceback.format_exc(), "rpcblock", Qgis.MessageLevel.Critical)
        return QgsProcessingException(tr(
            "{} failed: {}: {}. If the inputs are right, this is a fault of rpcblock: please "
            "report it (the details are in the 'rpcblock' tab of the log messages).").format(
                self.displayName(), type(exc).__name__, exc))

    def process(self, parameters, context, feedback):
        """The algorithm's work (subclasses): returns the results."""
        raise NotImplementedError
