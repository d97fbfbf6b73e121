"""rpcblock: QGIS Processing plugin for the block adjustment of RPC satellite images."""

import os

#: The warning pyproj gives, on its import, when it finds no PROJ data.
_PYPROJ_NO_DATA = "Valid PROJ data directory not found"


def classFactory(iface):  # noqa: N802 (QGIS plugin entry point)
    """Entry point QGIS calls; ``iface`` is None under qgis_process."""
    give_pyproj_proj_data()
    from .plugin import RpcBlockPlugin

    return RpcBlockPlugin(iface)


def give_pyproj_proj_data():
    """Have pyproj use PROJ's data folder (the one holding ``proj.db``) when
    it finds none of its own; returns the folder pyproj uses, None without
    pyproj or when no folder is found.

    QGIS's Python takes on the virtual environment first on PATH, and
    pyproj then looks for PROJ's data under that environment, finds none
    and warns "Valid PROJ data directory not found" (on the stderr of every
    qgis_process run). QGIS's PROJ, the library pyproj calls too, knows its
    folders: the first of them that holds ``proj.db`` is given to pyproj.
    Run before anything imports pyproj, so that the warning is not given
    for a folder that is then found."""
    import sys
    import warnings

    imported_before = "pyproj" in sys.modules
    with warnings.catch_warnings():
        if not imported_before:
            warnings.filterwarnings("ignore", message=_PYPROJ_NO_DATA, category=UserWarning)
        try:
            import pyproj.datadir
            from pyproj.exceptions import DataDirError
        except ImportError:
            return None
    try:
        return pyproj.datadir.get_data_dir()
    except DataDirError:
        pass
    from qgis.core import QgsProjUtils
    for folder in QgsProjUtils.searchPaths():
        if os.path.isfile(os.path.join(folder, "proj.db")):
            pyproj.datadir.set_data_dir(folder)
            return folder
    if not imported_before:
        warnings.warn(f"{_PYPROJ_NO_DATA} (neither pyproj nor QGIS's PROJ know a folder with "
                      "proj.db); pyproj's transformations may fail.", UserWarning)
    return None
