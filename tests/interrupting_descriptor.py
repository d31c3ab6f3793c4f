"""A descriptor for ``external`` that sends this process a real Ctrl-C (SIGINT) while describing one frame.

``LOOPCLOSURE_TEST_SIGINT_AT=N`` picks the call (1-based) that sends it; unset, it never does. The
frame is set by the environment, not by an option, so that the resumed run has the same configuration.
"""

from __future__ import annotations

import os
import signal

import cv2
import numpy as np

_calls = 0


def thumbnail(image: np.ndarray) -> np.ndarray:
    global _calls
    _calls += 1
    if _calls == int(os.environ.get("LOOPCLOSURE_TEST_SIGINT_AT", "0")):
        os.kill(os.getpid(), signal.SIGINT)
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return cv2.resize(gray, (8, 6), interpolation=cv2.INTER_AREA).astype(np.float64).ravel() / 255.0
