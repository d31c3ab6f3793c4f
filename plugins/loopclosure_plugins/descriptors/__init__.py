"""Global descriptors: PHOG (HTMap's), the learned ones (DIP-VAE, NetVLAD, GeM, LoST in ``learned/``),
descriptors read from files or computed by user code; the segmenters LoST uses; ``loopclosure train``.

Nothing heavy is imported here: each learned descriptor's factory imports torch and its module when
the plugin is chosen, so the core and the other plugins never load torch.
"""

from __future__ import annotations

from loopclosure import hookimpl

from .phog import PHOG


def _dipvae(size: int):
    def factory(**options):
        from .learned.dipvae import DipVaeDescriptor

        return DipVaeDescriptor(size=size, **options)

    return factory


def _netvlad(**options):
    from .learned.netvlad import NetVladDescriptor

    return NetVladDescriptor(**options)


def _netvlad_128(**options):
    from .learned.netvlad import NetVladDescriptor

    options.setdefault("crop", 128)
    return NetVladDescriptor(name="netvlad-128", **options)


def _gem(**options):
    from .learned.netvlad import GemDescriptor

    return GemDescriptor(**options)


def _lost(**options):
    from .learned.lost import LostDescriptor

    return LostDescriptor(**options)


# The required options are in the signature, so that a missing one is named before any work.
def _precomputed(path: str, metric: str, **options):
    from .precomputed import PrecomputedDescriptor

    return PrecomputedDescriptor(path=path, metric=metric, **options)


def _external(function: str, dim: int, t_nn: float, **options):
    from .external import ExternalDescriptor

    return ExternalDescriptor(function=function, dim=dim, t_nn=t_nn, **options)


def _frame_labels(**options):
    from .segmenters import FrameLabels

    return FrameLabels(**options)


@hookimpl
def register_descriptors(register):
    register("phog", PHOG, "Pyramid Histogram of Oriented Gradients (HTMap), 1260-d, chi-squared distance")
    register("dipvae-r64", _dipvae(64), "DIP-VAE posterior mean, 64x64 RGB input, 128-d, Euclidean")
    register("dipvae-r128", _dipvae(128), "DIP-VAE posterior mean, 128x128 RGB input, 128-d, Euclidean")
    register("netvlad", _netvlad, "NetVLAD on EfficientNet-Lite0 (ImageNet), PCA-whitened, Euclidean")
    register("netvlad-128", _netvlad_128, "NetVLAD cropped to its first 128 PCA dimensions, re-L2-normalised")
    register("gem", _gem, "GeM pooling (p=3) of EfficientNet-Lite0 features, 320-d, Euclidean")
    register("lost", _lost, "LoST: conv features pooled per semantic class (needs a segmenter), Euclidean")
    register("precomputed", _precomputed, "descriptors read from .npy/.npz files (offline use)")
    register("external", _external, "descriptors from a user function package.module:function")


@hookimpl
def register_segmenters(register):
    register("frame-labels", _frame_labels, "the frame's own label image (Frame.labels, e.g. the synthetic world)")


@hookimpl
def register_commands(cli):
    from .learned.commands import train_app

    cli.add_typer(train_app, name="train")
