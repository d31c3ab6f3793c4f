"""Which messages of a topic are frames: a bag-time range (``start``, ``duration`` in seconds from the
bag's first message) and every ``every``-th message of it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .reader import BagReader, TopicStream


@dataclass
class Selection:
    """The chosen messages of one topic: ``stream.get(k * every)`` is frame k."""

    stream: TopicStream
    every: int
    count: int  # frames
    times_ns: np.ndarray | None  # bag time of each frame, where it was read from the index or a pass

    def message(self, k: int):
        if not 0 <= k < self.count:
            raise IndexError(k)
        return self.stream.get(k * self.every)


def select(bag: BagReader, topic: str, types: tuple[str, ...], option: str, every=1, start=None,
           duration=None, times: bool = False) -> Selection:
    """The frames of ``topic``; with ``times`` (or a time range) their bag times are read up front."""
    every, start, duration = _check(bag, every, start, duration)
    connections = bag.connections(topic, types, option)
    start_ns = None if start is None else bag.start_ns + int(round(start * 1e9))
    stop_ns = None if duration is None else (start_ns or bag.start_ns) + int(round(duration * 1e9))
    stream = TopicStream(bag, connections, topic, start_ns, stop_ns)
    log_times = None
    if times or start is not None or duration is not None:
        log_times = bag.log_times(connections)
        lo = 0 if start_ns is None else int(np.searchsorted(log_times, start_ns, side="left"))
        hi = len(log_times) if stop_ns is None else int(np.searchsorted(log_times, stop_ns, side="left"))
        log_times = log_times[lo:hi]
        messages = len(log_times)
    else:
        messages = bag.count(connections)
    if messages == 0:
        span = "" if start is None and duration is None else f" between {start or 0:g} s and " \
            f"{'the end' if duration is None else f'{(start or 0) + duration:g} s'}"
        raise InputError(f"{bag.path}: no messages on {topic}{span}")
    count = math.ceil(messages / every)
    return Selection(stream, every, count, None if log_times is None else log_times[::every])


def _check(bag: BagReader, every, start, duration):
    try:
        every = int(every)
        start = None if start in (None, "") else float(start)
        duration = None if duration in (None, "") else float(duration)
    except (TypeError, ValueError):
        raise InputError(f"{bag.path}: every must be an integer, start and duration numbers of seconds "
                         f"(got every={every!r}, start={start!r}, duration={duration!r})") from None
    if every < 1:
        raise InputError(f"{bag.path}: every must be >= 1, got {every}")
    if (start is not None and start < 0) or (duration is not None and duration <= 0):
        raise InputError(f"{bag.path}: start must be >= 0 and duration > 0 seconds")
    return every, start, duration


def frame_rate(times_ns: np.ndarray | None) -> float | None:
    """Frames per second from the frames' bag times (their median step)."""
    if times_ns is None or len(times_ns) < 2:
        return None
    step = float(np.median(np.diff(times_ns))) * 1e-9
    return 1.0 / step if step > 0 else None


def nearest(times_ns: np.ndarray, at_ns: np.ndarray) -> np.ndarray:
    """For each time in ``at_ns``, the index of the nearest time in the sorted ``times_ns``."""
    right = np.clip(np.searchsorted(times_ns, at_ns), 0, len(times_ns) - 1)
    left = np.clip(right - 1, 0, len(times_ns) - 1)
    return np.where(np.abs(times_ns[left] - at_ns) <= np.abs(times_ns[right] - at_ns), left, right)
