"""The QGIS desktop under a virtual display, as a user meets the plugin:
every dialog opens without a horizontal scroll bar and with its help page,
the shipped models pass the designer's validation, the main model runs
from its dialog in the background, the desktop answering meanwhile, and the
matched-tie-point model runs on a real Pleiades pair
(scripts/desktop_check.sh; screenshots in its output folder)."""

import json
import os
import shutil
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _listing(folder):
    """{path under ``folder``: (size, mtime in ns)} of every file."""
    return {os.path.relpath(os.path.join(base, n), folder):
            (os.stat(os.path.join(base, n)).st_size, os.stat(os.path.join(base, n)).st_mtime_ns)
            for base, _, files in os.walk(folder) for n in files}


@pytest.mark.slow
def test_dialogs_and_models_in_the_desktop(tmp_path):
    if shutil.which("xvfb-run") is None and os.geteuid() != 0:
        pytest.skip("xvfb-run is not installed (apt-get install xvfb)")
    from dataclasses import replace

    from rpcblock.core.simulate.block import generate, subset, th1_like
    from rpcblock.core.simulate.output import write_block

    preset = th1_like()
    block = generate(replace(preset, dems=tuple(d for d in preset.dems if d.name == "srtm_like")))
    write_block(subset(block, cameras=("NAD",)), str(tmp_path / "block"))
    out = tmp_path / "desktop"
    from helpers import shared
    before = _listing(shared("shareloc"))
    subprocess.run(["bash", os.path.join(ROOT, "scripts", "desktop_check.sh"), str(out), "",
                    str(tmp_path / "block"), shared("shareloc")], check=True,
                   capture_output=True, timeout=400)
    # The real run's layers were made from copies: nothing appeared beside
    # the shared data (N44E005.hgt.aux.xml did, from the SRTM tile's layer).
    assert _listing(shared("shareloc")) == before
    report = json.loads((out / "report.json").read_text())
    assert report["provider_loaded"]
    dialogs = report["dialogs"]
    assert {"rpcblock:geoposition", "rpcblock:matchtiepoints", "rpcblock:rpcblock_workflow",
            "rpcblock:rpcblock_matched_workflow"} <= set(dialogs)
    for alg_id, d in dialogs.items():
        assert "error" not in d, (alg_id, d.get("error"))
        assert not d["horizontal_scrollbar"], (alg_id, d["too_wide"])
        assert (out / (alg_id.split(":")[1] + ".png")).stat().st_size > 10_000
        # What the algorithm needs is not called optional, although a script
        # may leave a column out for its default name (FieldWithDefault) and
        # the images may come from a list file instead (ImageLayers).
        assert not [t for t in d["optional_labels"] if t.startswith((
            "Images with RPCs", "Point id field", "Image id field", "Sample (column) field",
            "Line (row) field"))], (alg_id, d["optional_labels"])
        if not alg_id.endswith("workflow"):
            assert d["help_url"].startswith("file://"), alg_id
    for model_id, m in report["models"].items():
        assert m["valid"], (model_id, m["errors"])
        assert m["id_after_create"] == model_id
    # In a project with the measurements, GCPs and check points, the check
    # points active, the dialogs start on the measurement table and its
    # columns; without such a table QGIS's own choice (the active layer).
    pre = report["preselection"]
    assert "error" not in pre, pre.get("error")
    for alg_id in ("rpcblock:geoposition", "rpcblock:rpcblock_workflow"):
        assert pre["with_table"][alg_id]["layer"] == "measurements", pre
        assert pre["without_table"][alg_id]["layer"] == "checkpoints", pre
    assert pre["with_table"]["rpcblock:geoposition"]["fields"] == \
        ["point_id", "image_id", "sample", "line"], pre
    # The plugin manager's page links only the tags and the installed
    # folder: no homepage, tracker or repository on a host that cannot exist.
    manager = report["plugin_manager"]
    assert "error" not in manager, manager.get("error")
    assert manager["shows_plugin"], manager
    assert manager["links"] and not [u for u in manager["links"] if not u.startswith((
        "rpc2://search.tag/", "file://"))], manager
    # The matched-tie-point model on the real Ventoux Pleiades pair, no
    # GCP, from its dialog: every output loaded under its label, the free
    # network's points styled without an arrow scale (no check point).
    real = report["real_run"]
    assert "error" not in real, real.get("error")
    assert real["ok"] and real["tie_points"] >= 40, real
    assert {"Adjusted points", "Tie points on the ground", "left_image_ortho",
            "right_image_ortho"} <= set(real["layer_names"]), real
    assert real["legend"] == ["GCP", "reference GCP", "check point", "tie point"], real
    # QGIS 3.22 runs every model in the desktop's own thread; this one runs in
    # a background task (its children allow it), so the desktop's event loop
    # keeps turning: on the main thread its longest pause was 1.7 s here.
    run = report["model_run"]
    assert "error" not in run, run.get("error")
    assert run["ok"] and run["orthoimages"] == 4, run
    assert run["layers_after"] - run["layers_before"] == 7, run     # 3 tables/points + 4 orthos
    assert run["longest_pause_s"] < 0.5, run
    # The layers say what they are; a model names them by its output names,
    # which are ids for scripts (ADJUSTED_POINTS): the sinks take the labels.
    assert {"Adjusted points", "Image parameters", "Residuals per measurement"} <= \
        set(run["layer_names"]), run["layer_names"]
    # A geoposition run from its dialog that fails inside the algorithm, with
    # a report asked for: the log names the fault and does not claim an HTML
    # output (QGIS's dialog did, until hasHtmlOutputs() followed the run).
    failed = report["failed_run"]
    assert "error" not in failed, failed.get("error")
    assert failed["boxes_unticked"] == 3, failed
    assert failed["failed"] and failed["names_the_image"], failed
    # The same with the boxes ticked: QGIS would load the output layers, and
    # said they "were not correctly generated" below the error until a
    # failed run withdrew them; no output file is left either.
    loading = report["failed_run_loading"]
    assert "error" not in loading, loading.get("error")
    assert loading["boxes_ticked"] == 3 and loading["failed"] and loading["names_the_image"]
    assert not loading["not_generated_message"] and not loading["html_message"], loading
    assert loading["files_left"] == ["elsewhere.csv"], loading
    assert failed["html_message"] is False, failed
