"""First-party loopclosure plugins, one sub-package per kind, each registered through a ``loopclosure``
entry point (``pyproject.toml``):

- ``descriptors/``: global descriptors (PHOG; DIP-VAE, NetVLAD, GeM, LoST in ``learned/``; from files
  or user code) and the segmenters LoST uses
- ``features/``: local features (binary ORB and FAST variants; XFeat's float features)
- ``indexes/``: per-location indexes of local descriptors (binary and float inverted indexes)
- ``matchers/``: matchers of two images' local features (brute-force Hamming, mutual nearest
  neighbours, LighterGlue)

A new plugin goes in its kind's folder and is registered in that folder's ``__init__.py``; modules
that import torch are imported only inside the factory that needs them. ``torch_runtime`` (device,
threads, image tensors) and ``faiss_threads`` are shared across kinds.
"""
