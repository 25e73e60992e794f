"""The optional C++/OpenMP extension of torchsph: ``torchsph._ext._C``, the fused pair passes (docs/performance.md).

Everything else about the package is in ``pyproject.toml``. ``pip install --no-build-isolation -e .`` (the
Makefile's install, as for torch-cluster) compiles ``csrc/*.cpp`` against the installed torch with lean headers
(about 20-30 s on 2 cores). Without torch at build time, without a working C++ compiler, or with
``TORCHSPH_NO_EXT=1``, the package installs without it, and torchsph runs the pure-PyTorch pair path with one
warning (``torchsph._ext``).
"""
import os
import sys

from setuptools import setup

FLAGS = ["-O3", "-fopenmp", "-fno-math-errno", "-ffp-contract=off"]


def _skip(why: str) -> None:
    print(f"torchsph: building without the C++ pair passes ({why}); the pure-PyTorch path will be used",
          file=sys.stderr)


def extension():
    """(ext_modules, cmdclass) of the extension, or ([], {}) where it cannot be built."""
    if os.environ.get("TORCHSPH_NO_EXT") == "1":
        _skip("TORCHSPH_NO_EXT=1")
        return [], {}
    try:
        from torch.utils.cpp_extension import BuildExtension, CppExtension
    except Exception as exc:  # no torch in the build environment (pip's build isolation)
        _skip(f"torch is not importable at build time: {exc}")
        return [], {}

    class OptionalBuild(BuildExtension):
        """A failed compile (no compiler, an unsupported platform) leaves the package installable."""

        def run(self):
            try:
                super().run()
            except Exception as exc:  # noqa: BLE001 - any build failure means: no extension
                _skip(f"the build failed: {exc}")

        def build_extension(self, ext):
            try:
                super().build_extension(ext)
            except Exception as exc:  # noqa: BLE001
                _skip(f"the build failed: {exc}")

    ext = CppExtension("torchsph._ext._C", ["csrc/cells.cpp", "csrc/passes.cpp"], extra_compile_args=FLAGS,
                       extra_link_args=["-fopenmp"])
    return [ext], {"build_ext": OptionalBuild.with_options(use_ninja=True)}


ext_modules, cmdclass = extension()
setup(ext_modules=ext_modules, cmdclass=cmdclass)
