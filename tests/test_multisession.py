"""Localisation against a saved map: a second session, loaded from disk, closes loops with the first."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loopclosure.cli import main
from loopclosure.config import load_config
from loopclosure.detector import LoopDetector
from loopclosure.persistence import load_map, save_map


@pytest.mark.slow
def test_two_traversals_of_the_synthetic_world_saved_and_loaded_separately(tmp_path):
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence

    seq = SimSequence(SimConfig(frames=400, seed=2, width=320, height=240, world=DEMO_WORLD, drive=DEMO_DRIVE))
    # two sessions 20 s apart (the ground truth's window of recent frames), as two separate drives would be
    half, start = 120, 220
    first = LoopDetector(load_config(None, []), fps=5)
    for i in range(half):
        first.process(seq[i])
    save_map(first, tmp_path / "first.lcmap")
    del first

    second, _ = load_map(tmp_path / "first.lcmap")
    second.start_session()
    results = [second.process(seq[i]) for i in range(start, len(seq))]
    assert [r.index for r in results] == list(range(start, len(seq)))
    truth = seq.ground_truth_loops()
    cross = [(r.index, r.loop.match) for r in results if r.loop and r.loop.match < half]
    revisits = [i for i in range(start, len(seq)) if any(j < half for j in truth[i])]
    assert len(revisits) > 20  # the drive does come back to the first traversal's streets
    assert len(cross) >= len(revisits) // 3
    near_truth = [any(abs(m - j) <= 3 for j in truth[q]) for q, m in cross]
    assert np.mean(near_truth) >= 0.9, cross


@pytest.mark.slow
def test_winter_session_against_a_summer_map_of_nordland(shared_data, tmp_path):
    """Summer mapped and saved, winter run against the loaded map from the command line.

    At 64x32 pixels (enlarged 4x) ORB finds too little across seasons to verify a loop, so what
    this checks is the session mechanics and the hierarchy: winter frames are numbered after the
    map's and the true summer location is proposed far more often than the share of locations
    proposed.
    """
    root = shared_data / "nordland_64x32"
    if not (root / "summer").is_dir():
        pytest.skip(f"Nordland not found at {root}")
    spec = f"nordland:{root}?step=40&scale=4&seasons="
    with pytest.raises(SystemExit) as done:
        main(["run", spec + "summer", "--out", str(tmp_path / "summer"), "--save-map"])
    assert done.value.code in (0, None)
    with pytest.raises(SystemExit) as done:
        main(["run", spec + "winter", "--map", str(tmp_path / "summer" / "map.lcmap"), "--out", str(tmp_path / "winter")])
    assert done.value.code in (0, None)
    rows = [json.loads(line) for line in (tmp_path / "winter" / "frames.jsonl").read_text().splitlines()]
    summary = json.loads((tmp_path / "winter" / "summary.json").read_text())
    n = summary["frames"] // 2
    assert [r["index"] for r in rows] == list(range(2 * n)) and "cross_session_loops" in summary
    location = {r["index"]: r["location"] for r in rows}
    summer_locations = len({location[k] for k in range(n)})
    winter = rows[n:]
    hits = proposed = 0
    for r in winter:
        k = r["index"] - n
        true = {location[j] for j in range(max(0, k - 1), min(n, k + 2))}
        hits += bool(true & set(r["candidate_locations"]))
        proposed += len(r["candidate_locations"])
    share = proposed / len(winter) / summer_locations
    assert hits / len(winter) > 1.5 * share, (hits, len(winter), share)
