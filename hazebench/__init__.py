"""hazebench: synthetic hazy datasets and a benchmark for dehazing and depth in haze.

The core (``hazebench.physics``, ``hazebench.metrics``) is pure numpy/OpenCV and never
imports torch.
"""

import importlib.abc
import importlib.util
import sys
from pathlib import Path

__version__ = "0.1.0"


class _CheckoutFinder(importlib.abc.MetaPathFinder):
    """``hazebench.protocols`` and ``hazebench.baselines`` from the repository this package
    folder is in, in a source checkout.

    Those two live at the repository's top level (``protocols/``, ``baselines/``), and a wheel
    installs them as subfolders of ``hazebench/``. A checkout on ``sys.path`` has no such
    subfolders, so without this finder ``import hazebench.baselines`` would fail there, or,
    with hazebench installed in editable mode from another clone, silently import that
    clone's baselines and protocols beside this clone's code. Put first on ``sys.meta_path``,
    it makes both come from beside this ``hazebench/``, always."""

    def __init__(self, folders: dict[str, Path]):
        self.folders = folders

    def find_spec(self, name, path=None, target=None):
        folder = self.folders.get(name)
        if folder is None:
            return None
        return importlib.util.spec_from_file_location(name, folder / "__init__.py",
                                                      submodule_search_locations=[str(folder)])


def _install_checkout_finder() -> None:
    here = Path(__file__).resolve().parent
    folders = {f"hazebench.{name}": here.parent / name for name in ("protocols", "baselines")}
    if (here / "protocols").is_dir() or not all((f / "__init__.py").is_file() for f in folders.values()):
        return  # installed from a wheel: the subpackages are here
    sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _CheckoutFinder)
                        and type(f).__name__ != "_CheckoutFinder"]  # a reload's or another copy's
    sys.meta_path.insert(0, _CheckoutFinder(folders))


_install_checkout_finder()

__all__ = ["__version__", "open_dataset"]


def open_dataset(path, *, check_pixels: bool = True):
    """Open a dataset written by ``hazebench generate`` (see :mod:`hazebench.dataset`)."""
    from hazebench.dataset import open_dataset as _open

    return _open(path, check_pixels=check_pixels)
