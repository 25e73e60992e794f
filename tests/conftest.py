"""Test-session settings.

One intra-op thread for the whole session: the tests run many small tensor ops, for which one
thread is as fast as two on an idle 2-core machine and 10x faster on a shared one (spinning
OpenMP workers). Subprocesses started by tests inherit OMP_NUM_THREADS=1 as well.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.pop("TORCHSPH_COMPILE", None)  # the suite runs eager unless a test asks for the compiled step

import torch  # noqa: E402

torch.set_num_threads(1)

import pytest  # noqa: E402


def pytest_addoption(parser):
    parser.addoption("--device", default="cpu",
                     help="device of the device-parametrised tests (the `device` fixture): cpu or cuda")


@pytest.fixture
def device(request):
    """The torch device of ``--device`` (default cpu); skips when CUDA is asked for and missing."""
    dev = torch.device(request.config.getoption("--device"))
    if dev.type == "cuda" and not torch.cuda.is_available():
        pytest.skip("--device cuda: CUDA is not available")
    return dev
