"""Calling the core from an algorithm: its typed errors as Processing
errors, its progress callback and cancellation, and the time of each stage
of a run."""

import contextlib
import time
import warnings

import numpy as np
from qgis.core import QgsProcessingException

from ..core.errors import CancelledError, RpcBlockError
from .i18n import tr


def run_core(fn, *args, **kwargs):
    """Call a core function, turning its typed errors into Processing
    errors. numpy's floating-point warnings stay out of the user's log: the
    core checks its results itself."""
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return fn(*args, **kwargs)
    except CancelledError as exc:
        raise QgsProcessingException(tr("Cancelled: {}").format(exc)) from None
    except RpcBlockError as exc:
        raise QgsProcessingException(str(exc)) from None


def progress_callback(feedback, start=0.0, span=100.0):
    """A core progress callback: sets progress (``start`` + ``span`` times
    the fraction done, percent), returns True on cancel."""
    def callback(fraction):
        feedback.setProgress(start + span * float(fraction))
        return feedback.isCanceled()
    return callback


def stop_if_cancelled(feedback, where):
    """Raise the cancellation error when the user asked to cancel."""
    if feedback is not None and feedback.isCanceled():
        raise QgsProcessingException(tr("Cancelled ({}).").format(where))


class Stages:
    """The wall-clock seconds of a run's stages, in their order:
    ``with stages("reading the images"): ...``, then one log line."""

    def __init__(self):
        self.seconds = {}
        self.started = time.perf_counter()

    @contextlib.contextmanager
    def __call__(self, name):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

    def report(self, feedback):
        """One log line with the time of every stage and the run's own
        time since this object was made (``algorithm``), which the stages
        do not all cover."""
        if self.seconds:
            feedback.pushInfo("Timing: " + ", ".join(
                [f"{k} {v:.2f} s" for k, v in self.seconds.items()]
                + [f"algorithm {time.perf_counter() - self.started:.2f} s"]))
