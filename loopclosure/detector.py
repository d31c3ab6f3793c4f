"""The HTMap loop-closure detector: one frame in, one ``FrameResult`` out."""

from __future__ import annotations

import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

import numpy as np

from . import plugins
from .bayes import BayesFilter, likelihood_from_scores
from .config import Config
from .consistency import LoopConsistency
from .continuity import ThresholdCalibration, location_images
from .errors import ConfigError, PluginError
from .feature_store import FeatureStore
from .io import to_gray, to_uint8
from .image_graph import GRAPH_METRICS
from .image_words import ImageWords, nearest_needed, query_words
from .locations import LocationMap, UnindexedImages
from .recent import RECENT_SECONDS, RecentWindow
from .types import (Features, Frame, FrameResult, GlobalDescriptor, LocalFeatures, LocalIndex, LoopClosure, Matcher,
                    RestorableIndex, ShrinkableIndex, WordIndex)
from .verify import Verification, epipolar_threshold, prior_camera, verify_epipolar
from .words import LocationWords

STAGES = ("descriptor", "features", "proposals", "search", "filter", "verification", "update")


def resolve_recent_window(configured: int | None, fps: float | None = None,
                          sequence_length: int | None = None) -> int:
    """The number of recent frames that are never loop candidates.

    HTMap's 300 frames suit a 10-15 Hz camera but hide every loop of a short or sparsely
    sampled sequence, so by default: 20 s of frames when the frame rate is known, else a
    tenth of the sequence length, clamped to [10, 300]; 300 when neither is known.
    """
    if configured is not None:
        return configured
    if fps:
        return int(min(300, max(10, round(RECENT_SECONDS * fps))))
    if sequence_length:
        return int(min(300, max(10, sequence_length // 10)))
    return 300


def _check_descriptor(g: np.ndarray, plugin: GlobalDescriptor, frame: Frame) -> np.ndarray:
    g = np.asarray(g)
    if g.shape != (plugin.dim,) or not np.issubdtype(g.dtype, np.number):
        raise PluginError(
            f"descriptor plugin {plugin.name!r} returned shape {g.shape} dtype {g.dtype} for frame "
            f"{frame.name or frame.index}; its contract is a numeric vector of length {plugin.dim}"
        )
    return g.astype(np.float64)


def _check_features(f: Features, plugin: LocalFeatures, frame: Frame) -> Features:
    dtype = np.uint8 if plugin.descriptor_kind == "binary" else np.float32
    if (not isinstance(f, Features) or f.descriptors.dtype != dtype or f.descriptors.ndim != 2
            or f.points.shape != (f.descriptors.shape[0], 2)):
        raise PluginError(
            f"features plugin {plugin.name!r} broke its contract on frame {frame.name or frame.index}: "
            f"expected Features with N x 2 points and N x D {np.dtype(dtype).name} descriptors "
            f"({plugin.descriptor_kind})"
        )
    if f.size is None:
        f.size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
    return f


# what "auto" means for the index and the matcher, by the kind of the features' descriptors
AUTO_PLUGINS = {"index": {"binary": "obindex-ivf", "float": "float-index"},
                "matcher": {"binary": "bruteforce", "float": "mutual-nn"}}


def resolve_plugin_name(kind: str, name: str, descriptor_kind: str) -> str:
    """The plugin a configured name stands for: itself, or for ``auto`` the one that fits the features."""
    return AUTO_PLUGINS[kind][descriptor_kind] if name == "auto" else name


def _check_kinds(features: LocalFeatures, plugin, what: str, name: str) -> None:
    if features.descriptor_kind not in plugin.descriptor_kinds:
        raise PluginError(
            f"{what} plugin {name!r} takes {'/'.join(plugin.descriptor_kinds)} descriptors but features plugin "
            f"{features.name!r} gives {features.descriptor_kind} ones; set {what}.name to auto or to one for "
            f"{features.descriptor_kind} descriptors (loopclosure plugins)")


def _word_proposals(configured: int | None, index, name: str, flat: bool) -> int:
    """Locations proposed by words per frame: as configured, or for None one where the index has words
    (none in a flat search, which searches its one location anyway)."""
    if flat:
        return 0
    if configured is None:
        return 1 if isinstance(index, WordIndex) else 0
    if configured and not isinstance(index, WordIndex):
        raise ConfigError(f"detector.word_proposals needs an index with shared words (obindex-ivf, "
                          f"float-index); index plugin {name!r} has none")
    return configured


def _nearest_image_search(p, descriptor: GlobalDescriptor) -> str:
    """``detector.nearest_image_search``, checked against the settings and descriptor it needs
    (``auto``: hnsw where they allow it; a flat search proposes nothing, so it needs no graph)."""
    if p.flat:
        return "exact"
    if p.nearest_image_search == "auto":
        fits = (p.location_distance == "nearest_image" and p.max_proposals is not None
                and descriptor.metric in GRAPH_METRICS)
        return "hnsw" if fits else "exact"
    if p.nearest_image_search != "hnsw":
        return p.nearest_image_search
    if p.location_distance != "nearest_image":
        raise ConfigError("detector.nearest_image_search=hnsw needs detector.location_distance=nearest_image")
    if p.max_proposals is None:
        raise ConfigError("detector.nearest_image_search=hnsw needs detector.max_proposals: it proposes a fixed "
                          "number of locations")
    if descriptor.metric not in GRAPH_METRICS:
        raise ConfigError(f"detector.nearest_image_search=hnsw needs a euclidean or cosine descriptor; "
                          f"{descriptor.name!r} compares by {descriptor.metric}")
    return "hnsw"


DESCRIBE_STAGES = STAGES[:2]  # what describing a frame computes, each a plugin call


@dataclass
class Described:
    """A frame's global descriptor and local features (or why it is skipped), and what they cost;
    a part not yet computed is None (``describe(frame, stages=...)``), and ``process`` computes it."""

    descriptor: np.ndarray | None
    features: Features | None
    skipped: str | None
    timings: dict[str, float]


class LoopDetector:
    """Hierarchical loop-closure detection (HTMap with the 2023 study's corrections).

    Feed frames in order with :meth:`process`. Plugins are chosen by name in the
    configuration and built through the plugin registry, or passed in directly.
    """

    def __init__(self, config: Config | None = None, *, descriptor: GlobalDescriptor | None = None,
                 features: LocalFeatures | None = None, matcher: Matcher | None = None,
                 fps: float | None = None, sequence_length: int | None = None,
                 proposer: Callable[["LoopDetector", Frame, np.ndarray], list[int]] | None = None) -> None:
        self.config = config or Config()
        # replaces the descriptor's location proposals, e.g. by the ground truth's (the oracle mode)
        self.proposer = proposer
        c = self.config
        self.descriptor: GlobalDescriptor = descriptor or plugins.create("descriptor", c.descriptor.name, **c.descriptor.options)
        self.features: LocalFeatures = features or plugins.create("features", c.features.name, **c.features.options)
        kind = self.features.descriptor_kind
        self.matcher: Matcher = matcher or plugins.create(
            "matcher", resolve_plugin_name("matcher", c.matcher.name, kind), **c.matcher.options)
        self._index_spec = plugins.get_spec("index", resolve_plugin_name("index", c.index.name, kind))
        _check_kinds(self.features, self.matcher, "matcher", self.matcher.name)
        probe = self._new_index()
        _check_kinds(self.features, probe, "index", self._index_spec.name)
        # every location's index comes from this plugin: what it can do is asked once
        self._restorable, self._shrinkable = isinstance(probe, RestorableIndex), isinstance(probe, ShrinkableIndex)
        self.words: LocationWords | None = None  # the locations' bags of shared words, for word proposals
        self.word_proposals = _word_proposals(c.detector.word_proposals, probe, self._index_spec.name, c.detector.flat)
        self.image_words: ImageWords | None = None  # every image's fine words, for image word proposals
        if c.detector.image_word_proposals and not c.detector.flat:
            if not isinstance(probe, WordIndex):
                raise ConfigError(f"detector.image_word_proposals needs an index with shared words (obindex-ivf, "
                                  f"float-index); index plugin {self._index_spec.name!r} has none")
            self.image_words = ImageWords(probe.vocabulary_size, max_hamming=c.detector.image_word_max_hamming)
        # a flat search ignores both: it verifies from its search of every image
        if c.detector.verify_image_words and not c.detector.image_word_proposals and not c.detector.flat:
            raise ConfigError("detector.verify_image_words needs detector.image_word_proposals: the images it "
                              "verifies are the ones those proposals rank")
        if c.detector.image_search == "image_words" and not c.detector.image_word_proposals and not c.detector.flat:
            raise ConfigError("detector.image_search=image_words needs detector.image_word_proposals: the scores it "
                              "takes are the ones those proposals compute")
        if self.word_proposals or self.image_words is not None:
            self._word_source = probe  # empty: it only assigns descriptors to the shared words
        if self.word_proposals:
            self.words = LocationWords(probe.vocabulary_size)
        self.params = c.detector
        self.calibration = None
        if self.params.t_nn == "auto":
            self.calibration = ThresholdCalibration(self.descriptor.metric, location_images(fps))
        self.recent_window = resolve_recent_window(self.params.recent_window, fps, sequence_length)
        # in seconds where the frames have timestamps (recent.py)
        self.recent = RecentWindow(self.recent_window, self.params.recent_window is not None, fps, sequence_length)
        # with image_search=image_words the image words score the proposed locations' images: their
        # locations keep no index of local features (about 25 KB an image at 1,000 ORB features)
        self.indexes_images = c.detector.image_search == "index" or self.image_words is None
        if not self.indexes_images:
            self._restorable = self._shrinkable = False
        self.map = LocationMap(self.descriptor.metric, self._new_index if self.indexes_images else UnindexedImages,
                               self.params.location_update,
                               self.params.location_distance, _nearest_image_search(self.params, self.descriptor))
        self.filter = BayesFilter(sigma=self.params.filter_sigma)
        p = self.params
        self.t_inliers = p.t_inliers if p.t_inliers is not None else int(self.features.default_t_inliers)
        weak = p.t_inliers_weak if p.t_inliers_weak is not None else int(self.features.default_t_inliers_weak)
        ratio = p.inlier_ratio if p.inlier_ratio is not None else self.features.default_inlier_ratio
        self.inlier_ratio = float(ratio) if ratio else None
        self.t_inliers_ratio = p.t_inliers_ratio if p.t_inliers_ratio is not None else \
            int(self.features.default_t_inliers_ratio)
        self.consistency = None if not p.consistency or weak >= self.t_inliers else \
            LoopConsistency(weak, p.min_agreeing, p.consistency_radius, p.consistency_gap)
        self.active: int | None = None
        self.frame_ids: list[int] = []  # the caller's frame index of each mapped image
        self.image_features = FeatureStore()  # each mapped image's local features (and its index's state)
        self.image_descriptors: list[np.ndarray] = []
        self.image_cameras: list[np.ndarray | None] = []  # each mapped image's intrinsics, None where unknown
        self.map_id = uuid.uuid4().hex  # which map a checkpoint folder continues (persistence)
        self._next_index = 0
        self.session_start = 0  # first image of the current session; earlier sessions are never "recent"

    def _new_index(self) -> LocalIndex:
        return plugins.create("index", self._index_spec.name, **self.config.index.options)

    def __len__(self) -> int:
        return len(self.frame_ids)

    @property
    def t_nn(self) -> float:
        """The new-location threshold in use: set, calibrated on the sequence, or the descriptor's
        default (also while the calibration has measured too few images)."""
        t = self.params.t_nn
        if t == "auto" and self.calibration.value is not None:
            return self.calibration.value
        if t in ("auto", "descriptor"):
            return float(self.descriptor.default_t_nn)
        return float(t)

    # --- the online API -------------------------------------------------------------------

    def process(self, image: np.ndarray | Frame, index: int | None = None, name: str = "",
                timestamp: float | None = None, described: "Described | None" = None) -> FrameResult:
        """Process the next frame; return its location, the verified loop if any, and stage timings.

        ``timestamp`` (seconds) measures the recent window in time: give it for a live camera.
        ``described`` is the frame's descriptor and features computed ahead (``describe_batch``).
        """
        frame = image if isinstance(image, Frame) else Frame(
            index=self._next_index if index is None else index, image=image, name=name, timestamp=timestamp)
        self._next_index = frame.index + 1
        frame.image = to_uint8(np.asarray(frame.image))
        d = self._describe(frame, DESCRIBE_STAGES, described)
        timings = dict(d.timings)
        if d.skipped is not None:
            return self._skip(frame, d.skipped, timings)
        saved_belief = self.filter.belief.copy()
        try:
            result = self._detect(frame, d.descriptor, d.features, timings)
        except BaseException:
            self.filter.belief = saved_belief  # a failed frame leaves the state as it was
            raise
        result.timings_ms = timings
        return result

    def describe_batch(self, frames: Sequence[Frame], stages: Sequence[str] = DESCRIBE_STAGES) -> list["Described"]:
        """The global descriptors and local features (or only ``stages`` of them) of several frames,
        through the plugins' batch calls (``process(frame, described=...)`` then takes each); the stage
        times are shared equally. A batch a plugin cannot take is described frame by frame, so one bad
        frame skips only itself."""
        for frame in frames:
            frame.image = to_uint8(np.asarray(frame.image))
        try:
            out = [Described(None, None, None, {}) for _ in frames]
            if "descriptor" in stages:
                t0 = time.perf_counter()
                raw = np.asarray(self.descriptor.describe_batch(frames))
                ms = (time.perf_counter() - t0) * 1000 / len(frames)
                for k, frame in enumerate(frames):
                    out[k] = self._with_descriptor(frame, out[k], raw[k], ms)
            if "features" in stages:
                t0 = time.perf_counter()
                feats = self.features.extract_batch([to_gray(f.image) for f in frames])
                ms = (time.perf_counter() - t0) * 1000 / len(frames)
                for k, frame in enumerate(frames):
                    out[k] = self._with_features(frame, out[k], feats[k], ms)
            return out
        except Exception:  # e.g. one unreadable image in the batch: each frame alone says which
            return [self._describe(frame, stages) for frame in frames]

    def describe(self, frame: Frame, stages: Sequence[str] = DESCRIBE_STAGES) -> "Described":
        """One frame's global descriptor and local features, or only ``stages`` of them
        (``process(frame, described=...)`` takes them and computes the rest); it reads nothing of the
        map, so it may run on another thread while a frame is processed."""
        unknown = set(stages) - set(DESCRIBE_STAGES)
        if unknown:
            raise ValueError(f"unknown stages {sorted(unknown)}; the stages are {', '.join(DESCRIBE_STAGES)}")
        frame.image = to_uint8(np.asarray(frame.image))
        return self._describe(frame, stages)

    def _describe(self, frame: Frame, stages: Sequence[str], done: "Described | None" = None) -> "Described":
        """``done`` (or nothing) with the parts of ``stages`` it lacks computed."""
        d = done if done is not None else Described(None, None, None, {})
        if d.skipped is None and d.descriptor is None and "descriptor" in stages:
            t0 = time.perf_counter()
            try:
                raw = self.descriptor.describe(frame)
            except Exception as exc:  # one bad frame must not end a long run: skip it, say why
                return self._failed(d, "descriptor", f"descriptor plugin {self.descriptor.name!r} failed: "
                                    f"{type(exc).__name__}: {exc}", t0)
            d = self._with_descriptor(frame, d, raw, (time.perf_counter() - t0) * 1000)
        if d.skipped is None and d.features is None and "features" in stages:
            t0 = time.perf_counter()
            try:
                raw_feats = self.features.extract(to_gray(frame.image))
            except Exception as exc:
                return self._failed(d, "features", f"features plugin {self.features.name!r} failed: "
                                    f"{type(exc).__name__}: {exc}", t0)
            d = self._with_features(frame, d, raw_feats, (time.perf_counter() - t0) * 1000)
        return d

    @staticmethod
    def _failed(d: "Described", stage: str, reason: str, t0: float) -> "Described":
        timings = {**d.timings, stage: d.timings.get(stage, 0.0) + (time.perf_counter() - t0) * 1000}
        return Described(d.descriptor, d.features, reason, timings)

    def _with_descriptor(self, frame: Frame, d: "Described", raw: np.ndarray, ms: float) -> "Described":
        timings = {**d.timings, "descriptor": ms}
        if d.skipped is not None:  # the first reason stands
            return Described(d.descriptor, d.features, d.skipped, timings)
        g = _check_descriptor(raw, self.descriptor, frame)
        if not np.all(np.isfinite(g)):
            return Described(None, d.features, f"descriptor plugin {self.descriptor.name!r} returned non-finite "
                             "values", timings)
        return Described(g, d.features, d.skipped, timings)

    def _with_features(self, frame: Frame, d: "Described", raw_feats: Features, ms: float) -> "Described":
        timings = {**d.timings, "features": ms}
        if d.skipped is not None:
            return Described(d.descriptor, d.features, d.skipped, timings)
        feats = _check_features(raw_feats, self.features, frame)
        if len(feats) == 0:
            return Described(d.descriptor, None, "no keypoints", timings)
        return Described(d.descriptor, feats, d.skipped, timings)

    @staticmethod
    def _skip(frame: Frame, reason: str, timings: dict[str, float]) -> FrameResult:
        reason = " ".join(reason.split())  # one line, as OpenCV's multi-line messages are not
        return FrameResult(frame.index, None, skipped=reason, timings_ms=timings)

    def start_session(self) -> None:
        """Begin a new session on the current map: its images may close loops with every earlier session's."""
        self.session_start = len(self.frame_ids)
        self.active = None
        if self.consistency is not None:
            self.consistency.reset()
        self.recent.start_session()
        if len(self.filter):  # where the last session ended says nothing about where this one starts
            self.filter.belief = np.full(len(self.filter), 1.0 / len(self.filter))

    def _detect(self, frame: Frame, g: np.ndarray, feats: Features, timings: dict[str, float]) -> FrameResult:
        p = self.params
        eligible = self._eligible(frame)
        expected = self._expected_images(frame.index, eligible)
        with _timed(timings, "proposals"):
            # the assignment the search of the proposed locations then reuses (one per frame)
            frame_words = nearest_words = query = None
            word_images: list[int] = []  # the images that share the most fine words, to verify as well
            word_scores = None  # every old-enough image's fine-word score (image word proposals)
            if self.image_words is not None:
                assignments = p.image_word_assignments
                nearest_words = self._word_source.shared_words(feats.descriptors, nearest=nearest_needed(assignments))
                query = query_words(nearest_words, assignments)
                nearest_words = np.ascontiguousarray(nearest_words[:, :2])
                frame_words = nearest_words[:, 0]
                self.image_words.admit(eligible)
                word_scores = self.image_words.scores(query, feats.descriptors)
            elif self.words is not None:
                frame_words = self._word_source.shared_words(feats.descriptors)
            if p.flat:
                proposals = [0] if len(self.map) else []
            elif self.proposer is not None:
                proposals = self.proposer(self, frame, g)
            else:
                proposals = self.map.propose(g, p.t_llc, self.active, p.max_proposals, eligible)
                extra = set()
                if p.follow_belief and len(self.filter):
                    extra |= self._followed_locations(p.follow_belief)
                if expected is not None:  # where the revisit being tracked goes on
                    extra |= set(self.map.image_location[expected[0]:expected[1] + 1])
                if self.words is not None:  # places the frame's local features recall
                    self.words.admit(eligible)
                    extra |= set(self.words.most_similar(frame_words, self.word_proposals))
                if self.image_words is not None:  # places whose images share the frame's fine words
                    best = self.image_words.best_scored(word_scores, p.image_word_proposals, p.image_word_island)
                    extra |= set(self.image_words.locations_of(best, p.image_word_proposals))
                    word_images = best[: p.verify_image_words].tolist()
                if extra:
                    proposals = sorted(set(proposals) | extra)
        with _timed(timings, "search"):
            if self.indexes_images:
                scores = self._search(proposals, feats, eligible)
            else:
                scores = self._word_scores(proposals, word_scores)
        with _timed(timings, "filter"):
            self.filter.predict()
            if len(self.filter):
                self.filter.update(likelihood_from_scores(len(self.filter), scores))
            candidates = self._candidates(scores, expected)
            candidates += [int(i) for i in word_images if i not in candidates]  # verified last
        with _timed(timings, "verification"):
            loop, candidate, inliers = self._verify(frame, feats, candidates, eligible)
        with _timed(timings, "update"):
            location, opened = self._update_map(g, feats, frame, loop_image=candidate if loop else None,
                                                words=frame_words, nearest_words=nearest_words)
        return FrameResult(
            index=frame.index, location=location, loop=loop,
            candidate=None if candidate is None else self.frame_ids[candidate], candidate_inliers=inliers,
            candidate_locations=proposals, new_location=opened,
        )

    def _expected_images(self, frame_index: int, eligible: int) -> tuple[int, int] | None:
        """The old-enough images [lo, hi] where a tracked revisit continues, or None."""
        if self.consistency is None:
            return None
        window = self.consistency.expected(frame_index)
        if window is None:
            return None
        lo, hi = max(window[0], 0), min(window[1], eligible - 1)
        return (lo, hi) if lo <= hi else None

    def _candidates(self, scores: dict[int, float], expected: tuple[int, int] | None) -> list[int]:
        """The images to verify, in order: the filter's most probable ones (HTMap), the image this
        frame's own search scores highest, and the highest-scored image where a tracked revisit
        continues. The filter's belief lags a revisit by a frame or two (its likelihood only
        multiplies the prior by about 1-3), so on a sparse sequence its peak often sits on the
        image before the right one while the search already points at the right one."""
        # stable sorts of the scored images in their order (ties: the earlier), as arrays: a Python
        # key per image cost 0.4 ms a frame at a few hundred images
        images = np.fromiter(scores, np.int64, len(scores))
        by_belief = images[np.argsort(-self.filter.belief[images], kind="stable")[: self.params.verify_candidates]].tolist()
        by_score = images[np.argsort(-np.fromiter(scores.values(), np.float64, len(scores)), kind="stable")].tolist()
        chosen = list(by_belief)
        if self.params.verify_best_scored and by_score and by_score[0] not in chosen:
            chosen.append(by_score[0])
        if expected is not None and not any(expected[0] <= c <= expected[1] for c in chosen):
            chosen += [c for c in by_score if expected[0] <= c <= expected[1]][:1]
        return chosen

    def _verify(self, frame: Frame, feats: Features, candidates: list[int],
                eligible: int) -> tuple[LoopClosure | None, int | None, int]:
        """Verify the candidates in turn until one is a loop: alone with ``t_inliers`` inliers, or with
        ``t_inliers_weak`` when the recent frames agree (see ``consistency``), or alone with
        ``t_inliers_ratio`` that are at least ``inlier_ratio`` of its matches. When none is, and the
        best reached the weak count, its neighbours are verified as well (``verify_neighbours``), and
        a neighbour's own while each holds more inliers than the best before it."""
        p = self.params
        threshold = epipolar_threshold(p.ransac_threshold, frame.image.shape)
        # an unknown camera is assumed to be a prior one of the query image's size
        prior = prior_camera(frame.image.shape)
        camera = prior if frame.camera is None else np.asarray(frame.camera, dtype=np.float64)
        weakest = self.t_inliers if self.consistency is None else self.consistency.weak_inliers
        if self.inlier_ratio is not None:
            weakest = min(weakest, self.t_inliers_ratio)
        best: tuple[int, Verification] | None = None
        loop = None
        queue, verified = list(candidates), set()
        while queue and loop is None:
            image = queue.pop(0)
            if image in verified:
                continue
            # the first candidate's inliers are always counted (the PR curve of a run sweeps t_inliers
            # over them); a further one with fewer matches than a loop needs inliers is not worth a RANSAC
            v = self._verify_image(frame, feats, image, threshold, camera, prior,
                                   min_matches=weakest if verified else None)
            verified.add(image)
            if best is None or v.inliers > best[1].inliers:
                best = (image, v)
            if self._strong(v) or (self.consistency is not None
                                   and self.consistency.accepts(frame.index, image, v.inliers, self.t_inliers)):
                best = (image, v)
                loop = LoopClosure(frame.index, self.frame_ids[image], v.inliers,
                                   float(self.filter.belief[image]), v.query_points, v.match_points)
            elif not queue and p.verify_neighbours and best[1].inliers >= weakest:
                # the same place, seen weakly: the image beside it may be the view that matches
                near = range(best[0] - p.verify_neighbours, best[0] + p.verify_neighbours + 1)
                queue = [n for n in near if 0 <= n < eligible and n not in verified]
        if best is None:
            return None, None, 0
        if self.consistency is not None:
            self.consistency.record(frame.index, best[0], best[1].inliers, loop is not None)
        return loop, best[0], best[1].inliers

    def _strong(self, v: Verification) -> bool:
        """Whether a verification is a loop on its own: ``t_inliers`` inliers, or ``t_inliers_ratio``
        that are at least ``inlier_ratio`` of the matches (wrong pairs that reach many inliers on
        repetitive structure do so among many more matches)."""
        if v.inliers >= self.t_inliers:
            return True
        return self.inlier_ratio is not None and v.inliers >= self.t_inliers_ratio and \
            v.inliers >= self.inlier_ratio * v.matches

    def _verify_image(self, frame: Frame, feats: Features, image: int, threshold: float, camera: np.ndarray,
                      prior: np.ndarray, min_matches: int | None) -> Verification:
        """The epipolar verification of ``frame`` against the mapped ``image``."""
        p = self.params
        other = self.image_cameras[image]
        geometry = p.geometry
        if geometry == "auto":
            geometry = "essential" if frame.camera is not None and other is not None else "fundamental"
        return verify_epipolar(feats, self.image_features[image], self.matcher, p.ratio, threshold,
                               seed=p.seed * 1_000_003 + frame.index, geometry=geometry,
                               cameras=(camera, prior if other is None else other), min_matches=min_matches)

    def _eligible(self, frame: Frame) -> int:
        """How many of the mapped images (a prefix: they are in frame order) are old enough to be candidates."""
        return self.recent.eligible(self.frame_ids, self.session_start, frame.index, frame.timestamp)

    def _followed_locations(self, after: int) -> set[int]:
        """Locations of the filter's most probable image and the ``after`` images mapped after it.

        A revisit moves forward through the old traversal, so the images just after the belief's
        peak are where the next match is, even when the global descriptor does not propose them.
        """
        peak = int(np.argmax(self.filter.belief))
        stop = min(peak + after + 1, len(self.map.image_location))
        return set(self.map.image_location[peak:stop])

    def _search(self, proposals: list[int], feats: Features, eligible: int) -> dict[int, float]:
        """Scores of the proposed locations' images among the first ``eligible`` (the old-enough ones;
        others keep the filter's prior)."""
        scores: dict[int, float] = {}
        for loc_id in proposals:
            loc = self.map.locations[loc_id]
            if loc.images[0] >= eligible:
                continue  # every image of this location is too recent
            for image, s in loc.index.search(feats.descriptors, self.params.ratio).items():
                if image < eligible:
                    scores[image] = s
        return scores

    def _word_scores(self, proposals: list[int], word_scores: np.ndarray) -> dict[int, float]:
        """The fine-word scores of the proposed locations' old-enough images (those that share a word)."""
        scores: dict[int, float] = {}
        for loc_id in proposals:
            images = np.asarray(self.map.locations[loc_id].images)
            images = images[images < word_scores.size]
            hit = images[word_scores[images] > 0]
            scores.update(zip(hit.tolist(), word_scores[hit].tolist()))
        return scores

    def _update_map(self, g: np.ndarray, feats: Features, frame: Frame,
                    loop_image: int | None, words: np.ndarray | None = None,
                    nearest_words: np.ndarray | None = None) -> tuple[int, bool]:
        p = self.params
        m = self.map
        opened = False
        if p.flat:
            target = 0 if len(m) else m.open_location(g)
            opened = len(m.locations[0].images) == 0
        elif loop_image is not None and len(m.locations[m.image_location[loop_image]].images) < p.max_location_images:
            # a loop into a full location places the frame as if there were none: opening a location
            # instead would give every frame of a long revisit a location of its own
            target = m.image_location[loop_image]
            if self.active is not None:
                m.link(self.active, target)
        elif self.active is None:
            target, opened = m.open_location(g), True
        else:
            active = m.locations[self.active]
            far = float(m.distances(g)[self.active]) > self.t_nn
            if far or len(active.images) >= p.max_location_images:
                target, opened = m.open_location(g), True
                m.link(self.active, target)
            else:
                target = self.active
        if loop_image is not None and not p.flat:
            m.link(target, m.image_location[loop_image])  # also when the loop's location was full
        image = len(self.frame_ids)
        m.add_image(target, image, g, feats.descriptors if self.indexes_images else None)
        index = m.locations[target].index
        self.frame_ids.append(frame.index)
        self.recent.add(frame.timestamp)
        self.image_features.append(feats, index.added_state() if self._restorable else None,
                                   words if nearest_words is None else nearest_words)
        if self.words is not None:
            self.words.add(target, words)
        if self.image_words is not None:
            self.image_words.add(target, nearest_words, feats.descriptors)
        self.image_descriptors.append(g)
        self.image_cameras.append(None if frame.camera is None else np.asarray(frame.camera, dtype=np.float64))
        if self.calibration is not None:
            self.calibration.observe(g)
        self.filter.add_pose()
        if self._shrinkable and self.active is not None and self.active != target:
            m.locations[self.active].index.shrink()  # the map moves on: the location it leaves rarely grows again
        self.active = target
        return target, opened

    # --- views ----------------------------------------------------------------------------

    def image_to_location(self) -> dict[int, int]:
        """The caller's frame index -> location id of every mapped image."""
        return {f: loc for f, loc in zip(self.frame_ids, self.map.image_location)}


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + (time.perf_counter() - t0) * 1000.0
