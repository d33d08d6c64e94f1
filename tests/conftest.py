"""Shared test settings.

Tests run many small tensor operations; on a 2-core machine one intra-op thread per process
avoids oversubscription (the numbers checked are the same with any thread count). MuJoCo's
offscreen renderer uses EGL, which works headless on CPU machines, unless the user chose otherwise.
"""

import importlib.util
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch

torch.set_num_threads(1)

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture
def load_script(monkeypatch):
    """Imports a script under scripts/ (e.g. ``"bench/bench_dmp.py"``) as a module, registered
    in sys.modules for the test only (dataclasses look their module up there), its folder on
    sys.path as when it is run."""

    def load(relative: str):
        path = SCRIPTS / relative
        monkeypatch.syspath_prepend(str(path.parent))  # as `python path` does: its siblings import
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, spec.name, module)
        spec.loader.exec_module(module)
        return module

    return load
