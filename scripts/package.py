#!/usr/bin/env python3
"""Build the zip that QGIS's plugin manager installs ("Install from ZIP").

The zip holds one folder, ``rpcblock/``, with the plugin's runtime files only:
no tests, benchmarks, scripts, CI or development files.

Usage: python3 scripts/package.py [--output DIR]   (default DIR: dist/)
Prints the path of the zip.
"""

import argparse
import configparser
import os
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
INCLUDE_FILES = ("metadata.txt", "__init__.py", "plugin.py", "provider.py", "README.md",
                 "LICENSE")
INCLUDE_DIRS = ("algorithms", "core", "docs", "help", "icons", "models", "styles")
SKIP_PARTS = ("__pycache__",)
SKIP_SUFFIXES = (".pyc", ".pyo")


def version():
    cp = configparser.ConfigParser(interpolation=None)
    cp.read(os.path.join(ROOT, "metadata.txt"), encoding="utf-8")
    return cp["general"]["version"]


def files():
    for name in INCLUDE_FILES:
        if os.path.exists(os.path.join(ROOT, name)):
            yield name
    for d in INCLUDE_DIRS:
        for folder, dirs, names in os.walk(os.path.join(ROOT, d)):
            dirs[:] = sorted(x for x in dirs if x not in SKIP_PARTS)
            for name in sorted(names):
                if name.endswith(SKIP_SUFFIXES):
                    continue
                yield os.path.relpath(os.path.join(folder, name), ROOT)


def build(output):
    os.makedirs(output, exist_ok=True)
    path = os.path.join(output, f"rpcblock-{version()}.zip")
    tmp = path + ".part"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for rel in files():
            # Fixed timestamps make the zip reproducible byte for byte.
            info = zipfile.ZipInfo(os.path.join("rpcblock", rel), date_time=(2020, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with open(os.path.join(ROOT, rel), "rb") as f:
                z.writestr(info, f.read())
    os.replace(tmp, path)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", default=os.path.join(ROOT, "dist"))
    args = ap.parse_args(argv)
    print(build(args.output))
    return 0


if __name__ == "__main__":
    sys.exit(main())
