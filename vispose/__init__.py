"""VisPose: 6D object pose annotation on fisheye image sequences."""

from vispose.errors import VisposeError

__version__ = "0.1.0"

__all__ = ["VisposeError", "__version__"]
