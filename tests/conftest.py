"""Shared test settings.

Tests run many small tensor operations; on a 2-core machine one intra-op thread per process
avoids oversubscription (the numbers checked are the same with any thread count).
"""

import torch

torch.set_num_threads(1)
