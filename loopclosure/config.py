"""Configuration: validated pydantic sections, a ``load_config``/``write_config`` pair, and ``--set`` overrides."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .errors import ConfigError


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class DetectorConfig(_Section):
    """Thresholds of the detector; where a default differs from HTMap's, the htmap preset restores it."""

    t_nn: float | Literal["auto", "descriptor"] = Field(
        "auto", description="new-location distance threshold: a number; auto: measured on the sequence's first "
        "images so that locations hold about 20 s of frames (10 images without a frame rate), cut at the largest "
        "changes of view (see loopclosure.continuity; the descriptor's default until then); descriptor: the descriptor plugin's fixed default (HTMap)")
    t_llc: float = Field(0.65, ge=0, le=1, description="location proposal threshold on 1 - normalised distance")
    max_proposals: int | None = Field(
        3, ge=1, description="search at most this many of the proposed locations, the most similar (plus the "
        "active one, those of a tracked revisit or followed belief, and those proposed by words), so the search "
        "per frame stops growing with the map; None: every location above t_llc (HTMap)")
    ratio: float = Field(0.8, gt=0, le=1, description="nearest-neighbour ratio test")
    t_inliers: int | None = Field(
        None, ge=8, description="epipolar inliers that accept a loop on one frame's evidence; None: the features "
        "plugin's (ORB and FAST: 45, HTMap's)")
    consistency: bool = Field(
        True, description="also accept weaker matches (t_inliers_weak) when consecutive frames agree on the place; "
        "false: every loop needs t_inliers (HTMap)")
    t_inliers_weak: int | None = Field(
        None, ge=8, description="fewer inliers, down to this many, accept a loop when recent frames agree on the "
        "place (see min_agreeing); None: the features plugin's (ORB and FAST: 20)")
    inlier_ratio: float | None = Field(
        None, ge=0, le=1, description="also accept a loop on one frame's evidence with t_inliers_ratio inliers when "
        "they are at least this share of the matches; None: the features plugin's (XFeat: 0.7; ORB and FAST: no "
        "such test); 0: no such test")
    t_inliers_ratio: int | None = Field(
        None, ge=8, description="inliers that accept a loop alone when they reach inlier_ratio of the matches; "
        "None: the features plugin's (XFeat: 100)")
    min_agreeing: int = Field(
        3, ge=1, description="consecutive frames whose weak matches agree on one place before the last is "
        "accepted; a weak match continuing an accepted loop needs no more")
    consistency_radius: int = Field(
        3, ge=0, description="images apart, per frame elapsed, that two frames' matches may be and still agree")
    consistency_gap: int = Field(2, ge=1, description="frames apart that two agreeing hypotheses may be")
    max_location_images: int = Field(500, ge=1, description="a location holding this many images is full")
    recent_window: int | None = Field(
        None, ge=0,
        description="images this many frames recent are never candidates; None: the last 20 s by the frames' "
        "timestamps when they have them, else 20 s of frames at a known frame rate, else a tenth of the sequence "
        "length, clamped to [10, 300]",
    )
    location_update: Literal["pairwise", "members"] = Field(
        "pairwise", description="pairwise: L = (L + g) / 2 (the study); members: mean of all member images"
    )
    word_proposals: int | None = Field(
        None, ge=0, description="also search this many locations whose bag of the index's shared words is most like "
        "the frame's (TF-IDF cosine over the images old enough to be candidates; loopclosure.words), so a revisit "
        "the global descriptor ranks low is still searched; a number needs an index with shared words (obindex-ivf, "
        "float-index); None: one where the index has shared words, else none; 0: none (HTMap)")
    image_word_proposals: int = Field(
        0, ge=0, description="also search this many locations whose best old-enough image shares the most fine "
        "words with the frame (each descriptor's two nearest shared words; IDF-weighted votes over every image, "
        "loopclosure.image_words); needs an index with shared words (obindex-ivf, float-index); 0: none")
    image_word_island: int = Field(
        0, ge=0, description="image word proposals score an image by the sum over it and this many images either "
        "side (consecutive views of a place share its words); 0: each image alone")
    image_word_assignments: int = Field(
        1, ge=1, le=3, description="fine words each of the frame's descriptors looks up in the image word "
        "proposals: 1 its own (the pair of its two nearest shared words); 2 also that pair reversed; 3 also its "
        "nearest with its third nearest shared word (a revisit's descriptor near a word boundary swaps them)")
    image_word_max_hamming: int | None = Field(
        None, ge=0, le=64, description="image word proposals count a shared fine word only where the two "
        "descriptors' 64-bit signatures (a binary descriptor's first 64 bits, a float one's signs) differ in at "
        "most this many bits (Hamming embedding): look-alike places share fine words, the same corners share "
        "their bits as well; 8 bytes more per mapped descriptor; None: every shared fine word counts")
    image_search: Literal["index", "image_words"] = Field(
        "index", description="how the proposed locations' images are scored for the filter: index: each "
        "location's index of local features searched with the frame's descriptors (HTMap); image_words: the "
        "fine-word scores the image word proposals already computed for every image (no second search; needs "
        "image_word_proposals)")
    follow_belief: int = Field(
        0, ge=0, description="also search the locations of the filter's most probable image and this many images "
        "after it, so a revisit being tracked survives a weak proposal; 0: HTMap")
    location_distance: Literal["descriptor", "nearest_image"] = Field(
        "nearest_image", description="what a frame is compared with to propose locations: descriptor: each "
        "location's descriptor (HTMap); nearest_image: each location's nearest image old enough to be a candidate")
    nearest_image_search: Literal["exact", "hnsw", "auto"] = Field(
        "exact", description="how nearest_image finds the nearest images: exact: the distance to every image "
        "(linear in the map); hnsw: an HNSW graph (faiss), sub-linear, approximate, proposing the max_proposals "
        "locations whose nearest images it finds nearest (t_llc then does not apply); euclidean and cosine "
        "descriptors only; auto: hnsw where the descriptor and settings allow it, else exact")
    filter_sigma: float = Field(1.0, gt=0, description="std of the Bayes filter's Gaussian diffusion, in images")
    verify_candidates: int = Field(1, ge=1, description="most probable images verified, best first, until one "
                                   "passes (HTMap verifies 1)")
    geometry: Literal["auto", "essential", "fundamental"] = Field(
        "auto", description="verification model: essential: a calibrated essential matrix, inliers in front of "
        "both cameras (the source's intrinsics, else a prior camera); fundamental: HTMap's fundamental matrix; "
        "auto: essential where the source gives the intrinsics of both images, else fundamental")
    verify_image_words: int = Field(
        0, ge=0, description="also verify, after the other candidates, this many old-enough images that share "
        "the most fine words with the frame (those the image word proposals rank; needs image_word_proposals), "
        "so a revisit whose location's own search ranks another image first is still verified; 0: none")
    verify_best_scored: bool = Field(
        True, description="also verify the image this frame's own search scores highest, when the filter ranks "
        "another first (HTMap: no)")
    verify_neighbours: int = Field(
        1, ge=0, description="when no candidate is a loop but the best reached t_inliers_weak, also verify the "
        "images this many either side of it (the filter's peak lags a revisit by an image or two); 0: HTMap")
    ransac_threshold: float | None = Field(
        None, gt=0, description="epipolar distance (pixels) for a RANSAC inlier; None: 0.3% of the image "
        "diagonal (1.9 px at 512x384, 0.6 px at 160x120)")
    flat: bool = Field(False, description="search every past image, without locations (a baseline)")
    seed: int = Field(0, description="seed of RANSAC and every random choice")

    @field_validator("t_nn", mode="before")
    @classmethod
    def _t_nn_word_or_number(cls, value: Any) -> Any:
        # one message for the three spellings, instead of one per member of the union
        if isinstance(value, str) and value not in ("auto", "descriptor"):
            try:
                value = float(value)
            except ValueError:
                raise ValueError(f"a positive number, 'auto' or 'descriptor', not {value!r}") from None
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value <= 0:
            raise ValueError(f"a positive number, 'auto' or 'descriptor', not {value!r}")
        return value


class PluginChoice(_Section):
    """A plugin by name and the options passed to its factory."""

    name: str
    options: dict[str, Any] = Field(default_factory=dict)


class Config(_Section):
    """Everything a run needs, saved beside every result."""

    descriptor: PluginChoice = PluginChoice(name="phog")
    features: PluginChoice = PluginChoice(name="orb")
    # auto: the features' kind decides (binary: obindex-ivf and bruteforce; float: float-index and mutual-nn)
    index: PluginChoice = PluginChoice(name="auto")
    matcher: PluginChoice = PluginChoice(name="auto")
    detector: DetectorConfig = DetectorConfig()


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = tuple(str(p) for p in err["loc"])
        key = ".".join(loc)
        parts.append(f"{key}: {_unknown_key(loc) if err['type'] == 'extra_forbidden' else err['msg']}")
    return "; ".join(parts)


def _unknown_key(loc: tuple[str, ...]) -> str:
    """Why a key is unknown, and where it may belong: the section that holds it, or the nearest spelling."""
    import difflib

    sections = {name: field.annotation for name, field in Config.model_fields.items()}
    plugin_sections = [name for name, model in sections.items() if model is PluginChoice]
    detector_keys = sorted(DetectorConfig.model_fields)
    if len(loc) == 1:  # a top-level key: a section, or (with --set) a bare detector key
        name = loc[0]
        if name in DetectorConfig.model_fields:
            return f"not a section; {name} is a detector key, set it as detector.{name}"
        close = difflib.get_close_matches(name, list(sections) + detector_keys, n=1)
        hint = ""
        if close:
            hint = f"; did you mean {close[0]!r}?" if close[0] in sections else f"; did you mean detector key {close[0]!r}?"
        return f"unknown key (sections: {', '.join(sections)}; detector keys may drop 'detector.'){hint}"
    section, name = loc[0], loc[1]
    if section in plugin_sections:
        if name in DetectorConfig.model_fields:
            return f"{name} is a detector key: detector.{name}"
        return (f"a {section} section holds only name and options; a plugin option goes under "
                f"{section}.options.{name}")
    if name in PluginChoice.model_fields:
        return f"the plugins are chosen in the {', '.join(plugin_sections)} sections ({plugin_sections[0]}.{name})"
    close = difflib.get_close_matches(name, detector_keys, n=1)
    return "unknown detector key" + (f"; did you mean {section}.{close[0]}?" if close else "")


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """``update`` laid over ``base``, section by section (a section's unknown keys are kept for validation)."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def validate(data: dict[str, Any], source: str = "configuration") -> Config:
    """A ``Config`` from plain data, or a ``ConfigError`` naming the offending key."""
    try:
        return Config.model_validate(_merge(Config().model_dump(), data))
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_describe(exc)}") from None


PRESETS = Path(__file__).with_name("presets")


def presets() -> list[str]:
    """Names of the configurations shipped with the package (``--config NAME``)."""
    return sorted(p.stem for p in PRESETS.glob("*.yaml"))


def resolve_config_path(path: str | Path) -> Path:
    """A configuration file, or the shipped preset of that name when no such file exists."""
    path = Path(path)
    if not path.exists() and path.suffix == "" and (PRESETS / f"{path.name}.yaml").is_file():
        return PRESETS / f"{path.name}.yaml"
    return path


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Read a YAML or JSON configuration file or preset (or the defaults) and apply ``key=value`` overrides."""
    data: dict[str, Any] = {}
    source = "configuration"
    if path is not None:
        path = resolve_config_path(path)
        source = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError(f"cannot read configuration {path}: {exc.strerror} "
                              f"(shipped presets: {', '.join(presets())})") from None
        try:
            data = yaml.safe_load(text) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path} is not valid YAML/JSON: {str(exc).splitlines()[0]}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{path} must hold a mapping of sections, not {type(data).__name__}")
    for item in overrides or []:
        apply_override(data, item)
    return validate(data, source)


_DETECTOR_KEYS = set(DetectorConfig.model_fields)


def apply_override(data: dict[str, Any], item: str) -> None:
    """Apply one ``key=value`` (value parsed as YAML); a bare detector key may drop its section."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set expects key=value, got {item!r}")
    parts = key.split(".")
    if len(parts) == 1 and parts[0] in _DETECTOR_KEYS:
        parts = ["detector", parts[0]]
    try:
        # "none" too: Python's spelling of an unset key is what users type for one
        value = yaml.safe_load(raw) if raw.strip() and raw.strip().lower() != "none" else None
    except yaml.YAMLError:
        value = raw
    node = data
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {key}: {part!r} is not a section")
        node = child
    node[parts[-1]] = value


def write_config(config: Config, path: str | Path) -> None:
    """Write the configuration as YAML (readable back with :func:`load_config`)."""
    from .io import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(json.loads(config.model_dump_json()), sort_keys=False))
