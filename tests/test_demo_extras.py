"""The demo's extra steps beside the detection: the same results as in-process, progress relayed,
failures re-raised, and run-time plugins kept in this process."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from loopclosure import demo_extras, plugins
from loopclosure.hookspecs import hookimpl
from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_LIDAR, DEMO_WORLD
from loopclosure.sim.sequence import SimConfig, SimSequence


def small_drive() -> SimSequence:
    return SimSequence(SimConfig(frames=24, seed=2, width=96, height=72, world=DEMO_WORLD, drive=DEMO_DRIVE,
                                 lidar=DEMO_LIDAR))


def installed_extras() -> bool:
    return bool(plugins.load().hook.run_demo_extras.get_hookimpls())


@pytest.mark.slow
def test_extras_beside_give_what_they_give_in_process_and_relay_progress(tmp_path: Path) -> None:
    if not installed_extras():
        pytest.skip("no integration implements run_demo_extras (the SLAM integration is not installed)")
    sequence = small_drive()
    seen: list[tuple] = []
    beside = demo_extras.ExtrasBeside(tmp_path / "beside", sequence, lambda *m: seen.append(m)).results()
    here = demo_extras.run_extras(tmp_path / "here", sequence, lambda *m: None)
    assert beside == here and beside  # the same summaries, from a second process
    tasks = {m[0] for m in seen}
    assert tasks  # each extra reported progress under its own task name
    for task in tasks:
        done = [m[1] for m in seen if m[0] == task]
        assert done == sorted(done) and done[-1] == [m[2] for m in seen if m[0] == task][-1]
    for name in ("beside", "here"):  # and wrote its own folder
        assert any(p.name == "summary.json" for p in (tmp_path / name).rglob("*"))
    slam = [json.loads(p.read_text()) for p in (tmp_path / "beside").rglob("summary.json")]
    assert slam and all(s["frames"] == len(sequence) for s in slam)


@pytest.mark.slow
def test_a_failing_extra_raises_its_own_error_in_the_caller(tmp_path: Path) -> None:
    if not installed_extras():
        pytest.skip("no integration implements run_demo_extras (the SLAM integration is not installed)")
    blocked = tmp_path / "a file"
    blocked.write_text("")  # the extra cannot make its folder here: it fails in its own process
    with pytest.raises(NotADirectoryError):
        demo_extras.ExtrasBeside(blocked, small_drive(), lambda *m: None).results()


class LateExtra:
    """An extra registered at run time: a spawned process would not load it."""

    def __init__(self) -> None:
        self.calls = 0

    @hookimpl
    def run_demo_extras(self, out, sequence, progress) -> dict:
        self.calls += 1
        progress("late", 1, 1, "")
        return {"late_extra": len(sequence)}


@pytest.mark.slow
def test_an_extra_registered_at_run_time_runs_in_this_process(tmp_path: Path) -> None:
    from loopclosure.demo import run_demo

    extra = LateExtra()
    plugins.register(extra, name="late-extra")
    try:
        assert not demo_extras.can_run_beside()
        seen: list[tuple] = []
        summary = run_demo(tmp_path, frames=50, width=64, height=48, on_progress=lambda *m: seen.append(m),
                           beside=None)
    finally:
        plugins.unregister(extra)
    assert extra.calls == 1 and summary["late_extra"] == 50
    assert ("late", 1, 1, "") in seen


def test_the_feed_hands_over_what_the_detection_rendered_and_the_rest_is_rendered_alike() -> None:
    import queue

    import numpy as np

    sequence = small_drive()
    frames: queue.Queue = queue.Queue()
    feed = demo_extras.SensorFeed(sequence, frames, lambda: True)
    detected = [feed[i] for i in range(6)]  # the detection's pass sends frames 0-5
    feed.close()
    assert [f.index for f in detected] == list(range(6)) and detected[2].image.shape == (72, 96)
    sent = list(frames.queue)[:-1]
    fed = demo_extras.FedSequence.receiving(sequence, frames)
    # read as the SLAM reads: every scan in order, the images of some frames
    assert fed.scan(0) is sent[0][3] and fed.image(0) is sent[0][2]
    assert fed.scan(3) is sent[3][3] and fed.image(4) is sent[4][2]  # frames between are dropped
    late = fed.scan(2)  # behind the feed: rendered here, as the sequence renders it
    assert np.array_equal(late.points, sequence.scan(2).points)
    after = fed.image(9)  # after the feed ended
    assert np.array_equal(after.gray, sequence.image(9).gray) and not fed._received


def test_the_feed_stops_when_the_extras_stop_reading() -> None:
    import queue

    sequence = small_drive()
    alive = [True]
    feed = demo_extras.SensorFeed(sequence, queue.Queue(1), lambda: alive[0])
    feed[0]
    alive[0] = False  # their process ended: the full queue is not waited on
    assert feed[1].index == 1 and not feed._open
