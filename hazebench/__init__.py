"""hazebench: synthetic hazy datasets and a benchmark for dehazing and depth in haze.

The core (``hazebench.physics``, ``hazebench.metrics``) is pure numpy/OpenCV and never
imports torch.
"""

from pathlib import Path

__version__ = "0.1.0"


def _checkout_path() -> None:
    """In a source checkout, look for subpackages beside this folder as well.

    ``hazebench.protocols`` and ``hazebench.baselines`` live at the repository's top level
    (``protocols/``, ``baselines/``), and a wheel installs them as subfolders of
    ``hazebench/``. A checkout has no such subfolders, so this package's ``__path__`` (where
    Python looks for its subpackages) gets the repository's root after this folder: then
    ``import hazebench.baselines`` finds this checkout's own ``baselines/``, with no import
    hook, also when hazebench is installed in editable mode from another clone (the installed
    finder is asked only after the path). Modules of this folder come first; the root's other
    folders (tests, benchmarks) become importable under ``hazebench.`` too, which nothing does."""
    here = Path(__file__).resolve().parent
    root = here.parent
    if (here / "protocols").is_dir() or not all((root / name / "__init__.py").is_file()
                                                 for name in ("protocols", "baselines")):
        return  # installed from a wheel: the subpackages are here
    if str(root) not in __path__:
        __path__.append(str(root))


_checkout_path()

__all__ = ["__version__", "open_dataset"]


def open_dataset(path, *, check_pixels: bool = True):
    """Open a dataset written by ``hazebench generate`` (see :mod:`hazebench.dataset`)."""
    from hazebench.dataset import open_dataset as _open

    return _open(path, check_pixels=check_pixels)
