"""SilhoNet-Fisheye training and evaluation: the six variants of the paper (Sec. III-B), in PyTorch.

Needs the ``[train]`` extra (``pip install 'vispose[train]'``); the rest of the project imports
without torch. Modules, by concern:

* :mod:`~uwhandles.train.sampling`: the one bilinear sampling primitive and the ROI / gnomonic /
  virtual-perspective grids (torch versions of :mod:`vispose.spherical`);
* :mod:`~uwhandles.train.roi`: ROI frames and translation targets (numpy, via :mod:`vispose.spherical`);
* :mod:`~uwhandles.train.data`: COCO export -> ROI samples, image downsampling;
  :mod:`~uwhandles.train.batches`: dataset items and the collated batches the networks read;
* :mod:`~uwhandles.train.references`: rendered reference views and SilhoNet's canonical
  silhouettes (stage-1 targets and stage-2 inputs from one framing function; cached);
* :mod:`~uwhandles.train.model`, :mod:`~uwhandles.train.losses`: networks and symmetry-aware losses;
* :mod:`~uwhandles.train.config`: the YAML configuration; :mod:`~uwhandles.train.presets`: the
  shipped presets (``paper``, ``improved``, ``cpu_small``, ``cpu_study``) and ``--config`` stacking;
  :mod:`~uwhandles.train.checkpoint`;
* :mod:`~uwhandles.train.loop` (``uwhandles train``), :mod:`~uwhandles.train.predict`
  (``uwhandles predict``), :mod:`~uwhandles.train.study` (``uwhandles study``).
"""

from __future__ import annotations

from vispose.errors import VisposeError

#: the kind of output a training run folder is (named in its marker,
#: :data:`vispose.output_marker.OUTPUT_MARKER`, written as soon as the folder is made, so that a
#: run killed early is still resumed)
RUN_FOLDER_KIND = "training run folder"


def require_torch() -> None:
    """Raise a :class:`VisposeError` with the install hint when torch is missing."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise VisposeError(
            "training needs PyTorch, which is not installed", hint="pip install 'vispose[train]'"
        ) from None


__all__ = ["RUN_FOLDER_KIND", "require_torch"]
