"""scripts/realdata_table.py (issue 29, item 10), under --full: every real
set of ../shared/data runs end to end through qgis_process with the default
method and the planar one, and the table has a row for each."""

import importlib.util
import os

import pytest
from helpers import ROOT


def _script():
    path = os.path.join(ROOT, "scripts", "realdata_table.py")
    spec = importlib.util.spec_from_file_location("realdata_table", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_every_real_set_runs_end_to_end(tmp_path):
    table = _script()
    rows = table.main(["--methods", "3,0", "--work", str(tmp_path)])
    assert {r[0] for r in rows} == set(table.SETS)
    by = {(r[0], r[1]): r for r in rows}
    for name in ("spot7", "ventoux", "giza", "s2p", "quickbird"):
        for method in ("adaptive", "planar"):
            assert by[(name, method)][2] == "0", by[(name, method)]
    # The simulated bias of the QuickBird image moves its ground positions
    # by the datum shift the adjustment finds: the check points' error
    # before the adjustment. After it they must be well inside it.
    qb = by[("quickbird", "adaptive")]
    assert float(qb[6]) < 0.5 * float(qb[5]), qb
