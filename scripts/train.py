"""Train any registered learner on any task, logging to TensorBoard (``torchreps-train``).

    python scripts/train.py --task hockey --iterations 25 --samples 50
    python scripts/train.py --help
    tensorboard --logdir runs

The program is :mod:`torchreps.cli` (installed as the ``torchreps-train`` console script); its
docstring describes the run folder, resuming and the options.
"""

import sys

from torchreps.cli import main

if __name__ == "__main__":
    sys.exit(main())
