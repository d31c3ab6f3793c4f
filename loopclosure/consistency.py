"""Temporal consistency of loop hypotheses: a weak geometric match is a loop only when recent frames agree.

One frame's epipolar check cannot tell a weakly textured true revisit (15-40 inliers) from a
repetitive wrong place (up to ~45 inliers on an indoor set), but wrong places rarely line up
over consecutive frames. A *hypothesis* is a frame's best verified candidate with at least the
weak inlier count. Hypotheses agree when they are at most ``max_gap`` frames apart and their
matched images are at most ``radius`` images apart per frame elapsed (a revisit moves through
the old traversal at about the speed of the first pass, forwards or backwards).

A strong match (``t_inliers``) is accepted alone, as in HTMap. A weak one is accepted when it
continues an accepted loop (the chain of agreeing hypotheses ending at it holds one), or when
the chain has ``min_agreeing`` hypotheses: the first frames of a revisit seen only weakly are
accepted once that many consecutive frames point to the same place.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Hypothesis:
    """A frame's best verified candidate: the caller's frame index, the map image, its inliers."""

    frame: int
    image: int
    inliers: int
    accepted: bool


class LoopConsistency:
    """The recent hypotheses and the rule that turns a weak one into a loop."""

    def __init__(self, weak_inliers: int, min_agreeing: int = 3, radius: int = 3, max_gap: int = 2) -> None:
        if weak_inliers < 1 or min_agreeing < 1 or radius < 0 or max_gap < 1:
            raise ValueError("weak_inliers, min_agreeing and max_gap must be >= 1 and radius >= 0")
        self.weak_inliers = weak_inliers
        self.min_agreeing = min_agreeing
        self.radius = radius
        self.max_gap = max_gap
        # a chain cannot be longer than min_agreeing hypotheses and still matter, plus the loop it continues
        self.recent: deque[Hypothesis] = deque(maxlen=max(8, 2 * min_agreeing + 2))

    def agrees(self, earlier: Hypothesis, frame: int, image: int) -> bool:
        gap = frame - earlier.frame
        return 0 < gap <= self.max_gap and abs(image - earlier.image) <= self.radius * gap

    def chain(self, frame: int, image: int) -> tuple[int, bool]:
        """Length of the chain of agreeing hypotheses ending at (frame, image), itself included, and
        whether it holds an accepted loop."""
        length, accepted = 1, False
        frame_at, image_at = frame, image
        for earlier in reversed(self.recent):
            if earlier.frame >= frame_at:
                continue  # a hypothesis of this very frame (an earlier candidate) is not support
            if frame_at - earlier.frame > self.max_gap:
                break
            if self.agrees(earlier, frame_at, image_at):
                length += 1
                accepted = accepted or earlier.accepted
                frame_at, image_at = earlier.frame, earlier.image
                if length >= self.min_agreeing and accepted:
                    break
        return length, accepted

    def accepts(self, frame: int, image: int, inliers: int, t_inliers: int) -> bool:
        """Whether a match of ``frame`` with ``image`` is a loop: strong alone, weak when supported."""
        return inliers >= t_inliers or (inliers >= self.weak_inliers and self.is_consistent(frame, image))

    def is_consistent(self, frame: int, image: int) -> bool:
        """Whether a weak match of ``frame`` with ``image`` is supported by the recent hypotheses."""
        length, accepted = self.chain(frame, image)
        return accepted or length >= self.min_agreeing

    def expected(self, frame: int) -> tuple[int, int] | None:
        """Images [lo, hi] where ``frame``'s match lies if it continues the latest hypothesis, or None."""
        if not self.recent:
            return None
        last = self.recent[-1]
        gap = frame - last.frame
        if not 0 < gap <= self.max_gap:
            return None
        return last.image - self.radius * gap, last.image + self.radius * gap

    def record(self, frame: int, image: int, inliers: int, accepted: bool) -> None:
        """Remember a frame's best candidate when it reached the weak inlier count (or was accepted)."""
        if accepted or inliers >= self.weak_inliers:
            self.recent.append(Hypothesis(frame, image, inliers, accepted))

    def reset(self) -> None:
        self.recent.clear()
