"""Test-session settings.

One intra-op thread for the whole session: the tests run many small tensor ops, for which one
thread is as fast as two on an idle 2-core machine and 10x faster on a shared one (spinning
OpenMP workers). Subprocesses started by tests inherit OMP_NUM_THREADS=1 as well.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)
