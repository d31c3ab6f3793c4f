"""Torch set-up shared by the learned descriptors: device, thread count, and image batches as tensors."""

from __future__ import annotations

import os
from typing import Callable, Sequence

import numpy as np

from loopclosure.errors import InputError, PluginError
from loopclosure.types import Frame

# ImageNet statistics, RGB order, for the pretrained backbone
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def cpu_threads(threads: int | None = None) -> int:
    """``LOOPCLOSURE_TORCH_THREADS`` if set, else ``threads``, else up to 4: the CPU threads a model runs on."""
    return int(os.environ.get("LOOPCLOSURE_TORCH_THREADS", "0")) or threads or min(4, os.cpu_count() or 1)


def torch_device(device: str | None = None, threads: int | None = None):
    """The requested torch device, or CUDA when present, else the CPU.

    Threads: ``LOOPCLOSURE_TORCH_THREADS`` if set, else ``threads``, else up to 4. Torch's
    thread count is per process; on a busy machine more threads than free cores make every
    call wait on the slowest thread, so small models ask for one.
    """
    import torch

    threads = cpu_threads(threads)
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    if device:
        try:
            return torch.device(device)
        except RuntimeError as exc:
            raise PluginError(f"unknown torch device {device!r}: {exc}") from None
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def check_image(frame: Frame) -> np.ndarray:
    """The frame's image if it is a non-empty uint8 grey or BGR image, else an InputError naming the frame."""
    image = frame.image
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3) or image.size == 0 \
            or (image.ndim == 3 and image.shape[2] != 3):
        what = f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}"
        raise InputError(f"frame {frame.name or frame.index}: expected a uint8 grey or BGR image, got {what}")
    return image


def rgb_resized(frame: Frame, width: int, height: int) -> np.ndarray:
    """The frame as an RGB uint8 array of the given size (grey images are repeated to three channels)."""
    import cv2

    image = check_image(frame)
    h, w = image.shape[:2]
    interp = cv2.INTER_AREA if (w > width or h > height) else cv2.INTER_LINEAR
    if (w, h) != (width, height):
        image = cv2.resize(image, (width, height), interpolation=interp)
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    return image[:, :, ::-1]


def equalized(images: np.ndarray) -> np.ndarray:
    """uint8 images (H x W x C, or N of them) with each channel's histogram equalised.

    The image's exposure, contrast and white balance (any increasing map of each channel's
    values) no longer reach the descriptor: the same place under other light gives nearly the
    same input, which a reconstruction-trained encoder needs, as overall brightness is the
    largest thing it would otherwise learn to encode.
    """
    import cv2

    if images.ndim == 4:
        return np.stack([equalized(image) for image in images])
    if images.ndim == 2:
        return cv2.equalizeHist(np.ascontiguousarray(images))
    return np.dstack([cv2.equalizeHist(np.ascontiguousarray(images[:, :, c])) for c in range(images.shape[2])])


def batch_array(frames: Sequence[Frame], width: int, height: int, equalize: bool = False) -> np.ndarray:
    """An N x H x W x 3 float32 RGB array in [0, 1] (each channel's histogram equalised first when asked)."""
    array = np.stack([rgb_resized(f, width, height) for f in frames])
    if equalize:
        array = equalized(array)
    return array.astype(np.float32) * np.float32(1.0 / 255.0)


def batch_tensor(frames: Sequence[Frame], width: int, height: int, mean: np.ndarray | None = None,
                 std: np.ndarray | None = None, equalize: bool = False):
    """An N x 3 x H x W float tensor in [0, 1] (luminance equalised first when asked), or standardised
    by ``mean``/``std`` when given."""
    import torch

    array = batch_array(frames, width, height, equalize)
    if mean is not None:
        array = (array - mean) / std
    return torch.from_numpy(np.ascontiguousarray(array.transpose(0, 3, 1, 2)))


def describe_in_batches(frames: Sequence[Frame], batch_size: int, dim: int,
                        describe_chunk: Callable[[Sequence[Frame]], "object"]) -> np.ndarray:
    """``len(frames) x dim`` float32 descriptors, ``describe_chunk`` (a tensor or array per chunk of at
    most ``batch_size`` frames) run under torch's inference mode."""
    import torch

    out = np.zeros((len(frames), dim), dtype=np.float32)
    with torch.inference_mode():
        for start in range(0, len(frames), batch_size):
            chunk = frames[start:start + batch_size]
            values = describe_chunk(chunk)
            out[start:start + len(chunk)] = values.float().cpu().numpy() if torch.is_tensor(values) else values
    return out
