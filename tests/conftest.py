"""Shared test settings.

Tests run many small tensor operations; on a 2-core machine one intra-op thread per process
avoids oversubscription (the numbers checked are the same with any thread count). MuJoCo's
offscreen renderer uses EGL, which works headless on CPU machines, unless the user chose otherwise.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch

torch.set_num_threads(1)
