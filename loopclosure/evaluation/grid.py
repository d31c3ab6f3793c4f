"""The sweep's grid: ``--param`` values (lists, ranges, or ``auto`` bounds on t_nn) and grid points.

``t_nn=0.2,0.3,0.5`` lists values; ``t_nn=0.1:0.5:5`` is 5 values from 0.1 to 0.5 inclusive;
``t_nn=auto:8`` is 8 values, spaced geometrically, between the thresholds that give about
``--locations LO:HI`` locations (10:250 by default) for each descriptor on this sequence.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..config import DetectorConfig
from ..datasets.options import parse_spec
from ..errors import ConfigError


@dataclass(frozen=True)
class AutoRange:
    count: int


@dataclass
class GridPoint:
    descriptor: str  # plugin name, options in the spec: "phog?levels=2"
    params: dict[str, Any] = field(default_factory=dict)  # detector keys or dotted config keys
    oracle: bool = False

    @property
    def label(self) -> str:
        return self.descriptor + (" (oracle)" if self.oracle else "")

    @property
    def id(self) -> str:
        text = self.descriptor + ("+oracle" if self.oracle else "") + "".join(
            f"__{k}={_short(v)}" for k, v in sorted(self.params.items()))
        return re.sub(r"[^A-Za-z0-9_.=+-]+", "-", text)

    def as_dict(self) -> dict:
        return {"descriptor": self.descriptor, "params": dict(self.params), "oracle": self.oracle}

    @classmethod
    def from_dict(cls, d: dict) -> "GridPoint":
        return cls(d["descriptor"], dict(d.get("params", {})), bool(d.get("oracle", False)))


def _short(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def parse_param(text: str) -> tuple[str, list[Any] | AutoRange]:
    """``key=LIST|START:STOP:COUNT|auto:COUNT`` -> (key, values)."""
    import yaml

    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key or not raw:
        raise ConfigError(f"--param expects key=LIST or key=START:STOP:COUNT, got {text!r}")
    if key.split(".")[-1] not in DetectorConfig.model_fields and "." not in key:
        raise ConfigError(f"--param {key}: not a detector key ({', '.join(DetectorConfig.model_fields)})")
    if raw.startswith("auto:"):  # plain "auto" is a value: the detector's own calibrated t_nn
        _, _, count = raw.partition(":")
        if key != "t_nn":
            raise ConfigError(f"--param {key}=auto:COUNT: automatic bounds exist only for t_nn")
        try:
            return key, AutoRange(int(count))
        except ValueError:
            raise ConfigError(f"--param {text!r}: auto:COUNT needs a whole number of values") from None
    if raw.count(":") == 2:
        try:
            start, stop, count = (float(x) for x in raw.split(":"))
        except ValueError:
            raise ConfigError(f"--param {text!r}: START:STOP:COUNT must be numbers") from None
        values = np.linspace(start, stop, int(count)).tolist()
        return key, [int(v) for v in values] if key.endswith("t_inliers") else [round(v, 6) for v in values]
    return key, [yaml.safe_load(v) for v in raw.split(",") if v.strip()]


def expand_grid(descriptors: Sequence[str], params: dict[str, list[Any]], oracle: bool = False) -> list[GridPoint]:
    """Every descriptor x every combination of parameter values (x oracle off/on when ``oracle``)."""
    keys = sorted(params)
    points = []
    for d in descriptors:
        combos = itertools.product(*(params[k] for k in keys)) if keys else [()]
        for combo in combos:
            for o in ([False, True] if oracle else [False]):
                points.append(GridPoint(d, dict(zip(keys, combo)), o))
    return points


def descriptor_choice(spec: str) -> tuple[str, dict[str, Any]]:
    """``"phog?levels=2"`` -> ("phog", {"levels": 2})."""
    return parse_spec(spec)


# --- automatic t_nn bounds --------------------------------------------------------------------


def count_locations(descriptors: np.ndarray, metric: str, t_nn: float, update: str = "pairwise") -> int:
    """How many locations the new-location rule opens along the sequence (loops ignored)."""
    from ..distances import distance

    count, loc, total, members = 0, None, None, 0
    for g in descriptors:
        if loc is None or float(distance(metric, g, loc[None, :])[0]) > t_nn:
            count, loc, total, members = count + 1, g.copy(), g.copy(), 1
        else:
            members += 1
            total = total + g
            loc = 0.5 * (loc + g) if update == "pairwise" else total / members
    return count


def auto_t_nn(descriptors: np.ndarray, metric: str, count: int, lo_locations: int = 10,
              hi_locations: int = 250, update: str = "pairwise") -> list[float]:
    """``count`` t_nn values, geometric, between those giving about ``hi`` and ``lo`` locations."""
    from ..distances import distance

    d = np.asarray(descriptors, dtype=np.float64)
    steps = [float(distance(metric, d[k + 1], d[k][None, :])[0]) for k in range(len(d) - 1)]
    top = max(max(steps, default=1.0), 1e-9) * 4
    hi_locations = min(hi_locations, len(d))
    lo_locations = min(lo_locations, hi_locations)

    def threshold_for(target: int) -> float:
        a, b = np.log(top * 1e-6), np.log(top)  # count_locations falls as t_nn grows
        for _ in range(40):
            mid = 0.5 * (a + b)
            if count_locations(d, metric, float(np.exp(mid)), update) > target:
                a = mid
            else:
                b = mid
        return float(np.exp(b))

    t_small, t_large = threshold_for(hi_locations), threshold_for(lo_locations)
    if count <= 1:
        return [round(float(np.sqrt(t_small * t_large)), 6)]
    return [round(float(v), 6) for v in np.geomspace(t_small, t_large, count)]
