"""The HTML help page of every algorithm, shipped in ``help/`` and opened by
the dialog's Help button: what the algorithm does, then each input and
output as the dialog names it, with its default, its unit and its name in
scripts (``qgis_process``, ``processing.run``).

The pages are generated from the algorithms themselves
(``scripts/build_help.py``), so they say what the code does; a test fails
when a page is out of date."""

import html
import os

HELP_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "help")

CSS = ("body{font-family:sans-serif;max-width:60em;margin:1em auto;padding:0 1em;color:#222}"
       "table{border-collapse:collapse;width:100%}td,th{border:1px solid #ccc;padding:4px 6px;"
       "vertical-align:top;text-align:left}th{background:#eee}code{background:#f4f4f4}"
       ".small{color:#555;font-size:90%}")


def help_path(name: str) -> str:
    return os.path.join(HELP_DIR, f"{name}.html")


def _default_text(d):
    value = d.defaultValue()
    if value is None or value == "":
        return ""
    if d.type() == "enum":
        options = d.options()
        picks = value if isinstance(value, (list, tuple)) else [value]
        try:
            return ", ".join(options[int(v)] for v in picks)
        except (TypeError, ValueError, IndexError):
            return str(value)
    if d.type() == "boolean":
        return "yes" if value else "no"
    return str(value)


def _advanced(d):
    from .compat import FLAG_ADVANCED
    return bool(d.flags() & FLAG_ADVANCED)


def help_html(alg) -> str:
    """The help page of ``alg`` (a QgsProcessingAlgorithm), as HTML text."""
    e = html.escape
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(alg.displayName())}"
             f"</title><style>{CSS}</style></head><body>",
             f"<h1>{e(alg.displayName())}</h1>",
             f"<p class='small'>RPC Block Adjustment &rsaquo; {e(alg.group())} &middot; in "
             f"scripts: <code>rpcblock:{e(alg.name())}</code></p>"]
    for paragraph in alg.shortHelpString().split("\n\n"):
        parts.append("<p>" + e(paragraph).replace("\n", "<br>") + "</p>")
    inputs = [d for d in alg.parameterDefinitions() if not d.isDestination()]
    outputs = [d for d in alg.parameterDefinitions() if d.isDestination()]
    for title, rows in (("Inputs", [d for d in inputs if not _advanced(d)]),
                        ("Advanced inputs", [d for d in inputs if _advanced(d)]),
                        ("Outputs", outputs)):
        if not rows:
            continue
        parts.append(f"<h2>{title}</h2><table><tr><th>In the dialog</th><th>Default</th>"
                     "<th>What it is</th><th>In scripts</th></tr>")
        for d in rows:
            note = d.help() if hasattr(d, "help") else ""
            if d.type() == "enum":
                note = (note + " " if note else "") + "Choices: " + "; ".join(
                    f"{k} {o}" for k, o in enumerate(d.options())) + "."
            optional = " (optional)" if d.flags() & _optional_flag() else ""
            parts.append(f"<tr><td>{e(d.description())}{optional}</td>"
                         f"<td>{e(_default_text(d))}</td><td>{e(note)}</td>"
                         f"<td><code>{e(d.name())}</code></td></tr>")
        parts.append("</table>")
    numbers = [o for o in alg.outputDefinitions() if o.type() == "outputNumber"]
    if numbers:
        parts.append("<h2>Results</h2><p>" + ", ".join(
            f"<code>{e(o.name())}</code>" + (f" ({e(o.description())})"
                                             if o.description() != o.name() else "")
            for o in numbers) + "</p>")
    parts.append("<p class='small'>Conventions: pixels with the centre of the first pixel at "
                 "(0, 0) (the RPC's) unless the pixel convention says otherwise; degrees on "
                 "WGS84; heights in metres above the WGS84 ellipsoid. The README of the plugin "
                 "has the method, the figures and the command-line use.</p></body></html>\n")
    return "\n".join(parts)


def _optional_flag():
    from qgis.core import QgsProcessingParameterDefinition

    flag = getattr(getattr(__import__("qgis.core", fromlist=["Qgis"]).Qgis,
                           "ProcessingParameterFlag", None), "Optional", None)
    return flag if flag is not None else QgsProcessingParameterDefinition.Flag.FlagOptional
