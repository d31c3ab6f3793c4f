"""LoST (Garg et al. 2018): dense CNN features aggregated per semantic class, concatenated and normalised."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from loopclosure.errors import PluginError
from loopclosure.types import Frame

from ...torch_runtime import describe_in_batches
from ..segmenters import check_labels
from .backbone import Backbone
from .netvlad import VLAD_BLOCK

# the median distance between consecutive frames (every 5th frame, 0.5 s apart) of two drives of
# the synthetic world (seeds 0 and 1, 300 frames, 320 x 240, 9 classes, frame-labels): 0.406 and 0.380
DEFAULT_T_NN = 0.39


class LostDescriptor:
    """Per class c: the mean of the backbone features over the pixels labelled c, L2-normalised.

    Labels come from a segmenter plugin (``segmenter`` option, e.g. ``frame-labels``) and are
    resampled to the feature grid by area, so each feature cell weighs each class by its share
    of the cell. Labels outside ``0..num_classes-1`` are ignored; an absent class gives a zero block.
    """

    metric = "euclidean"

    def __init__(self, segmenter: str | None = None, segmenter_options: dict[str, Any] | None = None,
                 num_classes: int = 9, width: int = 320, height: int = 240, backbone_weights: str | None = None,
                 device: str | None = None, batch_size: int = 16, t_nn: float | None = None) -> None:
        from loopclosure import plugins

        known = sorted(plugins.registry()["segmenter"])
        if not segmenter:
            raise PluginError(
                "descriptor 'lost' needs a semantic segmentation source: set descriptor.options.segmenter "
                f"(installed segmenters: {', '.join(known) or 'none'}; 'frame-labels' uses the labels that "
                "frames of the synthetic world carry), e.g. --set descriptor.options.segmenter=frame-labels"
            )
        if num_classes < 1:
            raise PluginError(f"descriptor 'lost': num_classes must be positive, got {num_classes}")
        self.segmenter_name = segmenter
        self.segment = plugins.create("segmenter", segmenter, **(segmenter_options or {}))
        self.name = "lost"
        self.num_classes = num_classes
        self.batch_size = batch_size
        self.backbone = Backbone((VLAD_BLOCK,), width, height, device, backbone_weights)
        self.channels = self.backbone.channels[0]
        self.dim = num_classes * self.channels
        self.default_t_nn = float(t_nn) if t_nn else DEFAULT_T_NN

    def class_weights(self, frame: Frame, grid_h: int, grid_w: int) -> np.ndarray:
        """num_classes x grid_h x grid_w: each class's share of each feature cell."""
        import cv2

        labels = check_labels(np.asarray(self.segment(frame)), frame, self.segmenter_name)
        onehot = (labels[None] == np.arange(self.num_classes)[:, None, None]).astype(np.float32)
        return np.stack([cv2.resize(m, (grid_w, grid_h), interpolation=cv2.INTER_AREA) for m in onehot])

    def describe(self, frame: Frame) -> np.ndarray:
        return self.describe_batch([frame])[0]

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        import torch
        from torch.nn import functional as F

        def pooled_by_class(chunk: Sequence[Frame]):
            (features,) = self.backbone(chunk)  # N x D x h x w
            n, d, h, w = features.shape
            weights = torch.from_numpy(np.stack([self.class_weights(f, h, w) for f in chunk])).to(features.device)
            mass = weights.flatten(2).sum(-1, keepdim=True)  # N x C x 1
            pooled = torch.einsum("nchw,ndhw->ncd", weights, features) / mass.clamp(min=1e-6)
            pooled = F.normalize(pooled, dim=2)  # per-class blocks; empty classes stay zero
            return F.normalize(pooled.flatten(1), dim=1)

        return describe_in_batches(frames, self.batch_size, self.dim, pooled_by_class)
