"""hazebench: synthetic hazy datasets and a benchmark for dehazing and depth in haze.

The core (``hazebench.physics``, ``hazebench.metrics``) is pure numpy/OpenCV and never
imports torch.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
