"""The recent window: mapped images too recent to be loop candidates of the current frame.

Consecutive frames see the same place, so with the automatic window the images of the last
``RECENT_SECONDS`` are never candidates. When every frame of the current session carries a
timestamp (``Frame.timestamp`` in seconds, never decreasing), the window is measured on those
timestamps: right for a live camera at any rate and for a dataset with ``times.txt``. Otherwise
it is a number of frames, from ``detector.resolve_recent_window`` (the one definition of that
number): 20 s at a known frame rate, else a tenth of a known sequence length, else 300.

A window that hides every mapped image finds nothing, silently: so it says so once, with a
``RecentWindowWarning``, at the last frame of a sequence of known length, or, on a stream whose
rate and length are both unknown (HTMap's 300 frames), after ``HIDDEN_WARNING_IMAGES`` images.
"""

from __future__ import annotations

import bisect
import math
import warnings

from .errors import LoopClosureWarning

RECENT_SECONDS = 20.0
HIDDEN_WARNING_IMAGES = 100
# times read from text lose their last digits: a frame exactly RECENT_SECONDS old is old enough,
# as a frame exactly the window's number of frames old is
_STAMP_TOLERANCE_S = 1e-6


class RecentWindowWarning(LoopClosureWarning):
    """The recent window has hidden every mapped image from the search: no loop could be found."""


class RecentWindow:
    """Which mapped images are old enough to be candidates, in seconds where the frames say when."""

    def __init__(self, frames: int, configured: bool, fps: float | None = None,
                 sequence_length: int | None = None) -> None:
        self.frames = frames  # the window in frames, used where timestamps are not known
        self.seconds = None if configured else RECENT_SECONDS
        self.sequence_length = sequence_length
        # a stream whose rate and length are both unknown gets HTMap's 300 frames, which the caller may
        # not expect; a window the caller chose (directly or by the frame rate) is left alone
        self._default_window = not configured and not fps and not sequence_length
        if configured:
            self._origin = "detector.recent_window"
        elif fps:
            self._origin = f"{RECENT_SECONDS:g} s at fps={fps:g}"
        elif sequence_length:
            self._origin = f"a tenth of the {sequence_length} frames"
        else:
            self._origin = "HTMap's, as neither the frame rate nor the sequence length is known"
        self.stamps: list[float] = []  # per mapped image, NaN where unknown
        self._session_timed = True  # every image of this session has a timestamp, in order
        self._last_stamp = -math.inf
        self._warned = False

    def start_session(self) -> None:
        """A new session's timestamps start again: only its own images are compared in time."""
        self._session_timed, self._last_stamp = True, -math.inf

    def add(self, timestamp: float | None) -> None:
        """Record the timestamp of the image just mapped."""
        stamp = math.nan if timestamp is None else float(timestamp)
        if not stamp >= self._last_stamp:  # unknown (NaN) or going back in time
            self._session_timed = False
        else:
            self._last_stamp = stamp
        self.stamps.append(stamp)

    def restore(self, stamps: list[float], session_start: int) -> None:
        """Set the timestamps of a map read back from a file."""
        self.stamps = []
        self.start_session()
        for k, stamp in enumerate(stamps):
            if k == session_start:
                self.start_session()
            self.add(None if math.isnan(stamp) else stamp)

    def timed(self, timestamp: float | None) -> bool:
        """Whether the window of a frame with this timestamp is measured in seconds."""
        return (self.seconds is not None and self._session_timed and timestamp is not None
                and float(timestamp) >= self._last_stamp)

    def eligible(self, frame_ids: list[int], session_start: int, index: int, timestamp: float | None) -> int:
        """How many of the mapped images (a prefix: they are in frame order) are old enough for this frame."""
        timed = self.timed(timestamp)
        if timed:
            old = bisect.bisect_right(self.stamps, float(timestamp) - self.seconds + _STAMP_TOLERANCE_S,
                                      lo=session_start)
        else:
            old = bisect.bisect_right(frame_ids, index - self.frames)
        eligible = max(old, session_start)
        if eligible == 0 and frame_ids and not self._warned:
            self._warn_if_hidden_too_long(len(frame_ids), index, timed)
        return eligible

    def describe(self, timed: bool) -> str:
        return f"{self.seconds:g} s of the frames' timestamps" if timed else f"{self.frames} frames: {self._origin}"

    def _warn_if_hidden_too_long(self, mapped: int, index: int, timed: bool) -> None:
        advice = ("for a live camera give each frame's time, process(image, timestamp=t), so the window is "
                  f"{RECENT_SECONDS:g} s; for an image list give LoopDetector(..., sequence_length=len(images)); "
                  "or set detector.recent_window")
        if self.sequence_length:
            if index < self.sequence_length - 1:
                return
            message = (f"the recent window ({self.describe(timed)}) hid every earlier image from each of the "
                       f"{self.sequence_length} frames, so no loop could be searched"
                       + ("" if timed or self.seconds is None else f"; {advice}"))
        elif self._default_window and not timed and mapped >= HIDDEN_WARNING_IMAGES:
            message = (f"the recent window ({self.describe(timed)}) has hidden all {mapped} images mapped so far "
                       f"from the search: no loop is found before frame {self.frames}; {advice}")
        else:
            return
        self._warned = True
        warnings.warn(message, RecentWindowWarning, stacklevel=6)  # the caller of process()
