"""Moving cars drive their lanes, stay clear of the vehicle, and each sensor sees them when it looks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from loopclosure.sim import textures as tx
from loopclosure.sim.lidar import Lidar, scan, scan_times
from loopclosure.sim.props import CAR
from loopclosure.sim.sequence import EGO_CLEARANCE_M, SimConfig, SimSequence
from loopclosure.sim.traffic import LANE_OFFSET_M
from loopclosure.sim.world import World, WorldParams

SMALL = WorldParams(blocks_x=3, blocks_y=3, block_min=30.0, block_max=45.0, traffic_per_km=40.0)
QUIET = Lidar(range_noise=0.0, dropout=0.0, elevation_error_deg=0.0, range_offset_error=0.0, canopy_depth=0.0)


@pytest.fixture(scope="module")
def seq() -> SimSequence:
    return SimSequence(SimConfig(frames=150, seed=4, width=160, height=120, world=SMALL, lidar=QUIET))


def _moving(world: World, seen: World) -> np.ndarray:
    """Centres (n x 2) of the moving cars in ``seen``: the boxes after the world's own props."""
    extra = seen.props.p0[len(world.props):].reshape(-1, 4, 2), seen.props.p1[len(world.props):].reshape(-1, 4, 2)
    return np.concatenate(extra, axis=1).mean(axis=1)


def test_cars_keep_the_right_hand_lane_at_their_own_speed() -> None:
    world = World(3, SMALL)
    cars = world.traffic
    assert len(cars) > 20 and set(np.unique(cars.direction)) == {-1.0, 1.0}
    a, b = cars.centres(10.0), cars.centres(10.5)
    step = np.where(cars.axis == 0, b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
    wrapped = np.abs(step) > 0.5 * cars.length  # came back at the street's start
    np.testing.assert_allclose(step[~wrapped], 0.5 * cars.direction[~wrapped] * cars.speed[~wrapped])
    across = np.where(cars.axis == 0, a[:, 0], a[:, 1]) - cars.line
    # driving +y the right is +x; driving +x the right is -y
    np.testing.assert_allclose(across, np.where(cars.axis == 0, 1, -1) * cars.direction * LANE_OFFSET_M)
    along = np.where(cars.axis == 0, a[:, 1], a[:, 0])
    assert np.all((along >= cars.start) & (along <= cars.start + cars.length))
    boxes = cars.boxes(10.0)
    assert np.all(boxes[:, 0] == CAR)
    long_side = np.where(cars.axis == 0, boxes[:, 4], boxes[:, 3])  # a car is long along its street
    np.testing.assert_allclose(long_side, cars.half_length)
    np.testing.assert_array_equal(World(3, SMALL).traffic.phase, cars.phase)  # from the seed alone


def test_a_frame_has_the_cars_in_range_and_none_inside_the_vehicle(seq: SimSequence) -> None:
    tr = seq.trajectory
    seen = 0
    for i in range(0, len(seq), 5):
        centres = _moving(seq.world, seq.world_at(i))
        seen += len(centres)
        d = centres - [tr.x[i], tr.y[i]]
        c, s = np.cos(tr.yaw[i]), np.sin(tr.yaw[i])
        ahead, left = d @ [c, s], d @ [-s, c]
        assert not np.any((np.abs(ahead) < EGO_CLEARANCE_M[0]) & (np.abs(left) < EGO_CLEARANCE_M[1]))
        assert np.all(np.hypot(d[:, 0], d[:, 1]) < 60.0)
    assert seen > 10
    empty = SimSequence(SimConfig(frames=20, seed=4, width=160, height=120,
                                  world=dataclasses.replace(SMALL, traffic_per_km=0.0)))
    assert empty.world_at(10) is empty.world and len(empty.world.traffic) == 0


def test_the_lidar_sees_each_car_where_it_was_when_the_head_looked_its_way(seq: SimSequence) -> None:
    i = max(range(10, len(seq)), key=lambda k: len(_moving(seq.world, seq.world_at(k))))
    camera, lidar = _moving(seq.world, seq.world_at(i)), _moving(seq.world, seq.world_at(i, lidar=True))
    assert len(camera) == len(lidar) > 0
    pose = seq.lidar_pose(i)
    local = (np.column_stack([camera, np.full(len(camera), pose[2, 3])]) - pose[:3, 3]) @ pose[:3, :3]
    earlier = (1.0 - scan_times(np.arctan2(local[:, 1], local[:, 0]))) / seq.fps  # seconds before the frame
    moved = np.linalg.norm(camera - lidar, axis=1)
    cars = seq.world.traffic
    # match each box to its car by the distance it moved: speed times how much earlier it was seen
    assert np.all(moved <= cars.speed.max() * earlier + 1e-9) and np.any(moved > 0.05)
    s = scan(seq.world_at(i, lidar=True), seq.lidar, pose)
    hits = s.points[s.labels == tx.PROP, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    near = np.min(np.linalg.norm(hits[:, None, :2] - lidar[None], axis=2), axis=1) < 2.5
    assert near.sum() > 20  # the scan returns from the moving cars


def test_the_camera_shows_the_cars_ahead(seq: SimSequence) -> None:
    tr = seq.trajectory

    def ahead(k: int) -> int:
        d = _moving(seq.world, seq.world_at(k)) - [tr.x[k], tr.y[k]]
        bearing = np.arctan2(d[:, 1], d[:, 0]) - tr.yaw[k]
        return int(np.sum((np.abs(np.angle(np.exp(1j * bearing))) < np.radians(30)) & (np.hypot(*d.T) < 30)))

    i = max(range(len(seq)), key=ahead)
    assert ahead(i) > 0
    still = SimSequence(SimConfig(frames=150, seed=4, width=160, height=120, lidar=QUIET,
                                  world=dataclasses.replace(SMALL, traffic_per_km=0.0)))
    moving, empty = seq.image(i), still.image(i)
    changed = moving.labels != empty.labels
    assert changed.sum() > 20
    assert np.all(moving.labels[changed] == tx.PROP)  # a car drawn in front of what was there


def test_sim_writes_the_traffic_it_was_given_and_rebuilds_it(tmp_path, capsys) -> None:
    import json

    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["sim", "--frames", "3", "--size", "64x48", "--no-lidar", "--no-color", "--traffic", "-1",
              "--out", str(tmp_path / "bad")])
    assert exc.value.code != 0 and "--traffic" in capsys.readouterr().err
    assert not (tmp_path / "bad" / "world.json").exists()
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--frames", "3", "--size", "64x48", "--no-lidar", "--no-color", "--traffic", "30",
              "--out", str(tmp_path / "s")])
    assert exc.value.code == 0
    meta = json.loads((tmp_path / "s" / "world.json").read_text())
    assert meta["config"]["world"]["traffic_per_km"] == 30.0
    rebuilt = SimSequence(SimConfig.from_dict(meta["config"]))
    assert meta["world"]["cars"] == len(rebuilt.world.traffic) > 0
