"""loopclosure: hierarchical visual loop closure (HTMap) with pluggable global descriptors."""

from .hookspecs import hookimpl
from .types import BinaryIndex, Features, Frame, FrameResult, GlobalDescriptor, LocalFeatures, LocalIndex, LoopClosure, Matcher

__version__ = "0.1.0"

__all__ = [
    "hookimpl", "BinaryIndex", "LocalIndex", "Features", "Frame", "FrameResult", "GlobalDescriptor", "LocalFeatures",
    "LoopClosure", "Matcher", "LoopDetector", "Config", "load_config", "write_config", "__version__",
]


def __getattr__(name: str):
    # The detector and configuration pull in OpenCV and pydantic; plugins only need the types.
    if name == "LoopDetector":
        from .detector import LoopDetector
        return LoopDetector
    if name in ("Config", "load_config", "write_config"):
        from . import config
        return getattr(config, name)
    raise AttributeError(name)
