"""UWHandles: dataset toolkit for 6D pose estimation on underwater fisheye images."""

__version__ = "0.1.0"
