"""hazebench: synthetic hazy datasets and a benchmark for dehazing and depth in haze.

The core (``hazebench.physics``, ``hazebench.metrics``) is pure numpy/OpenCV and never
imports torch.
"""

__version__ = "0.1.0"

__all__ = ["__version__", "open_dataset"]


def open_dataset(path, *, check_pixels: bool = True):
    """Open a dataset written by ``hazebench generate`` (see :mod:`hazebench.dataset`)."""
    from hazebench.dataset import open_dataset as _open

    return _open(path, check_pixels=check_pixels)
