"""The QGIS desktop under a virtual display, as a user meets the plugin:
every dialog opens without a horizontal scroll bar and with its help page,
and the shipped models pass the designer's validation
(scripts/desktop_check.sh; screenshots in its output folder)."""

import json
import os
import shutil
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.slow
def test_dialogs_and_models_in_the_desktop(tmp_path):
    if shutil.which("xvfb-run") is None and os.geteuid() != 0:
        pytest.skip("xvfb-run is not installed (apt-get install xvfb)")
    out = tmp_path / "desktop"
    subprocess.run(["bash", os.path.join(ROOT, "scripts", "desktop_check.sh"), str(out)],
                   check=True, capture_output=True, timeout=400)
    report = json.loads((out / "report.json").read_text())
    assert report["provider_loaded"]
    dialogs = report["dialogs"]
    assert {"rpcblock:geoposition", "rpcblock:matchtiepoints", "rpcblock:rpcblock_workflow",
            "rpcblock:rpcblock_matched_workflow"} <= set(dialogs)
    for alg_id, d in dialogs.items():
        assert "error" not in d, (alg_id, d.get("error"))
        assert not d["horizontal_scrollbar"], (alg_id, d["too_wide"])
        assert (out / (alg_id.split(":")[1] + ".png")).stat().st_size > 10_000
        if not alg_id.endswith("workflow"):
            assert d["help_url"].startswith("file://"), alg_id
    for model_id, m in report["models"].items():
        assert m["valid"], (model_id, m["errors"])
        assert m["id_after_create"] == model_id
