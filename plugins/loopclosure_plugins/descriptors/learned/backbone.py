"""The pretrained EfficientNet-Lite0 trunk as a dense feature extractor for frames."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from loopclosure.errors import InputError
from loopclosure.types import Frame

from ...torch_runtime import IMAGENET_MEAN, IMAGENET_STD, batch_tensor, torch_device
from .weights import load_torch


class Backbone:
    """Frames -> feature maps of the named blocks of EfficientNet-Lite0, inputs resized to width x height.

    ``weights`` replaces the package's ImageNet weights with a state dict of the same layout
    (e.g. a backbone fine-tuned for place recognition).
    """

    def __init__(self, blocks: Sequence[int], width: int = 320, height: int = 240, device: str | None = None,
                 weights: str | None = None) -> None:
        from .efficientnet_lite import BLOCKS, pretrained

        if width < 32 or height < 32:
            raise InputError(f"backbone input must be at least 32 x 32 pixels, got {width} x {height}")
        self.blocks = tuple(sorted(blocks))
        self.width, self.height = width, height
        self.device = torch_device(device)
        layer = "block15" if max(self.blocks) > 10 else "block10"
        model = pretrained(layer)
        if weights:
            path = Path(weights).expanduser()
            if not path.is_file():
                raise InputError(f"backbone weights {path}: no such file")
            state = load_torch(path, "backbone")
            try:
                model.load_state_dict(state, strict=False)
            except RuntimeError as exc:
                raise InputError(f"backbone weights {path} do not fit EfficientNet-Lite0: {str(exc).splitlines()[0]}") from None
        self.model = model.to(self.device).eval()
        self.channels = [BLOCKS[b][4] for b in self.blocks]

    def __call__(self, frames: Sequence[Frame]):
        """A list of N x C x h x w tensors, one per requested block (call under torch.inference_mode)."""
        x = batch_tensor(frames, self.width, self.height, IMAGENET_MEAN, IMAGENET_STD).to(self.device)
        return self.model.features(x, self.blocks)
