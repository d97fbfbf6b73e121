#!/usr/bin/env python3
"""Write help/<algorithm>.html, the page the dialog's Help button opens, from
every algorithm of the provider:

    source scripts/env.sh && .venv/bin/python scripts/build_help.py
"""

import os


def main():
    from qgis.core import QgsApplication

    app = QgsApplication([], False)
    app.initQgis()
    from rpcblock.algorithms import all_algorithms
    from rpcblock.algorithms.helppages import HELP_DIR, help_html, help_path

    os.makedirs(HELP_DIR, exist_ok=True)
    for alg in all_algorithms():
        alg.initAlgorithm()
        with open(help_path(alg.name()), "w", encoding="utf-8") as f:
            f.write(help_html(alg))
        print(help_path(alg.name()))


if __name__ == "__main__":
    main()
