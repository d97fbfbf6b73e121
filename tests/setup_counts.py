"""A pytest plugin that counts what the suite builds: every fixture's set-ups
and the simulator's ``generate`` calls (in all and by test file), with their
CPU seconds (process time, which a loaded machine inflates less than wall
time; a fixture's seconds include those of the fixtures it asks for).

    RPCBLOCK_SETUP_COUNTS=/tmp/counts bash scripts/test.sh -q -p setup_counts

Each test process writes ``<folder>/<worker>.json`` when its session ends;
``python tests/setup_counts.py /tmp/counts`` adds them up and prints them.
Not loaded unless named with ``-p``.
"""

import json
import os
import sys
import time
from collections import Counter, defaultdict

import pytest

import rpcblock.core.simulate.block as _block

_COUNTS = Counter()
_CPU = defaultdict(float)
_GENERATE = _block.generate


def _counted_generate(*args, **kwargs):
    t0 = time.process_time()
    try:
        return _GENERATE(*args, **kwargs)
    finally:
        # Also by the test file that asked (through a fixture or itself).
        where = os.environ.get("PYTEST_CURRENT_TEST", "?").split("::")[0]
        for key in ("generate()", f"generate() in {where}"):
            _COUNTS[key] += 1
            _CPU[key] += time.process_time() - t0


# Patched when the plugin is imported (with -p, before any test module is):
# the test modules' `from ... import generate` then bind the counted one.
_block.generate = _counted_generate


@pytest.hookimpl(hookwrapper=True)
def pytest_fixture_setup(fixturedef, request):
    t0 = time.process_time()
    yield
    _COUNTS[fixturedef.argname] += 1
    _CPU[fixturedef.argname] += time.process_time() - t0


def pytest_sessionfinish(session):
    folder = os.environ.get("RPCBLOCK_SETUP_COUNTS")
    if not folder:
        return
    os.makedirs(folder, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    if worker == "main" and hasattr(session.config, "workerinput"):
        worker = session.config.workerinput["workerid"]
    if worker == "main" and session.config.pluginmanager.hasplugin("dsession"):
        return                  # the xdist controller runs no test
    with open(os.path.join(folder, f"{worker}.json"), "w") as f:
        json.dump({"counts": dict(_COUNTS), "cpu_s": dict(_CPU)}, f, indent=1, sort_keys=True)


def _summary(folder):
    counts, cpu = Counter(), defaultdict(float)
    for name in sorted(os.listdir(folder)):
        if name.endswith(".json"):
            with open(os.path.join(folder, name)) as f:
                d = json.load(f)
            counts.update(d["counts"])
            for k, v in d["cpu_s"].items():
                cpu[k] += v
    for k, n in sorted(counts.items(), key=lambda kv: -cpu[kv[0]]):
        print(f"{n:5d}  {cpu[k]:8.1f} s  {k}")


if __name__ == "__main__":
    _summary(sys.argv[1])
