"""The synthetic world: geometry agrees between camera and LiDAR, motion is plausible, output is deterministic."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from loopclosure.sim import textures as tx
from loopclosure.sim.groundtruth import (LoopCriterion, facade_views, format_csv, format_ranges, loops_from_poses,
                                        loops_from_views, view_overlap)
from loopclosure.sim.lidar import scan as lidar_scan
from loopclosure.sim.noise import rng_for
from loopclosure.sim.sequence import SimConfig, SimSequence
from loopclosure.sim.world import World, WorldParams

SMALL = WorldParams(blocks_x=3, blocks_y=3, block_min=30.0, block_max=45.0)


@pytest.fixture(scope="module")
def seq() -> SimSequence:
    return SimSequence(SimConfig(frames=400, seed=3, width=160, height=120, world=SMALL))


def test_world_is_small_and_seeded() -> None:
    a, b, c = World(5), World(5), World(6)
    assert len(a.buildings) > 50
    np.testing.assert_array_equal(a.walls.p0, b.walls.p0)
    assert not np.array_equal(a.street_x, c.street_x)
    # footprints are counter-clockwise, so the outward normal of every wall is on its right
    for bld in a.buildings[:20]:
        x, y = bld.corners[:, 0], bld.corners[:, 1]
        assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_lidar_point_lies_on_the_surface_the_camera_sees(seq: SimSequence) -> None:
    i = 120
    im = seq.image(i)
    # a scan taken at the image's instant (a real one is skewed over its revolution, see
    # test_sim_world); the camera renders the road as the plane under its wheels, the LiDAR
    # sees the road's camber and kerbs, so depths are compared on what stands on it
    lidar = replace(seq.lidar, rolling=False)
    taken = lidar_scan(seq.world, lidar, seq.lidar_pose(i), rng_for(3, 31, i), seq.calibration)
    standing = ~np.isin(taken.labels, [tx.ROAD])
    points = taken.points[standing, :3].astype(np.float64)
    # LiDAR points into the camera frame with the calibration (KITTI's Tr), then into the image
    cam = (seq.camera_from_lidar[:3, :3] @ points.T).T + seq.camera_from_lidar[:3, 3]
    in_front = cam[:, 2] > 1.0
    uv = (seq.camera.K @ cam[in_front].T).T
    uv = uv[:, :2] / uv[:, 2:]
    depth = cam[in_front, 2]
    h, w = im.depth.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    u = uv[inside, 0].astype(int)
    v = uv[inside, 1].astype(int)
    depth = depth[inside]
    seen = im.depth[v, u]
    assert inside.sum() > 500
    # away from depth edges (a neighbouring pixel may see another surface), depths agree to centimetres
    smooth = np.ones_like(seen, bool)
    for du, dv in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = im.depth[np.clip(v + dv, 0, h - 1), np.clip(u + du, 0, w - 1)]
        smooth &= np.abs(nb - seen) < 0.05 * seen
    rel = np.abs(seen[smooth] - depth[smooth]) / depth[smooth]
    assert smooth.sum() > 300
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.05
    labels = im.labels[v[smooth], u[smooth]]
    assert np.all(np.isin(labels, [tx.FACADE, tx.WINDOW, tx.DOOR, tx.SIGN, tx.PROP]))
    assert np.any(np.isin(labels, [tx.FACADE, tx.WINDOW, tx.DOOR, tx.SIGN]))  # walls, not only road


def test_labels_cover_sky_road_and_facades(seq: SimSequence) -> None:
    labels = seq.image(200).labels
    for label in (tx.SKY, tx.ROAD, tx.FACADE, tx.WINDOW):
        assert (labels == label).mean() > 0.005, tx.LABEL_NAMES[label]
    assert (labels[: labels.shape[0] // 4] == tx.SKY).mean() > (labels[-labels.shape[0] // 4:] == tx.SKY).mean()


def test_poses_are_consistent_with_the_motion(seq: SimSequence) -> None:
    tr = seq.trajectory
    assert np.allclose(np.diff(tr.t), 1 / seq.fps)
    step = np.hypot(np.diff(tr.x), np.diff(tr.y))
    # displacement per frame matches the speed profile (m/s at 10 Hz)
    np.testing.assert_allclose(step, 0.5 * (tr.speed[1:] + tr.speed[:-1]) / seq.fps, rtol=0.1, atol=0.02)
    assert tr.speed.max() <= seq.config.drive.max_speed + 1e-6 and tr.speed.mean() > 4.0
    assert np.abs(tr.yaw_rate()).max() < 1.0  # rad/s: corners are taken slowly
    # the vehicle moves where it heads (no sideways sliding beyond the slow lane wander)
    heading = np.stack([np.cos(tr.yaw[:-1]), np.sin(tr.yaw[:-1])], axis=1)
    motion = np.stack([np.diff(tr.x), np.diff(tr.y)], axis=1)
    cos = np.sum(heading * motion, axis=1) / np.maximum(step, 1e-9)
    assert np.percentile(cos[step > 0.1], 1) > 0.97
    # 6-DoF camera pose: rotation proper, optical axis along the heading (tilted by the road's
    # grade), mounted at the camera height above the ground under the wheels
    for i in (0, 150, 399):
        T = seq.camera_pose(i)
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        axis = R[:2, 2] / np.linalg.norm(R[:2, 2])
        np.testing.assert_allclose(axis, [np.cos(tr.yaw[i]), np.sin(tr.yaw[i])], atol=1e-9)
        assert abs(R[2, 2]) < np.sin(np.radians(5))  # a road's grade, not a ramp
        wheels = seq.world.ground.vehicle(tr.x[i], tr.y[i], tr.yaw[i])[0]
        assert abs(T[2, 3] - wheels - seq.camera.mount_height) < 0.05


def test_route_revisits_streets_in_both_directions() -> None:
    from scipy.spatial import cKDTree

    s = SimSequence(SimConfig(frames=2500, seed=0, width=32, height=24, world=SMALL))
    xy, yaw, t = s.positions(), s.trajectory.yaw, s.trajectory.t
    same = opposite = 0
    for i, near in enumerate(cKDTree(xy).query_ball_point(xy, 6.0)):
        earlier = [j for j in near if t[j] < t[i] - 20]
        same += any(np.cos(yaw[j] - yaw[i]) > 0.85 for j in earlier)
        opposite += any(np.cos(yaw[j] - yaw[i]) < -0.85 for j in earlier)
    assert same > 200 and opposite > 100


def test_same_seed_same_bytes_and_different_seed_differs() -> None:
    cfg = SimConfig(frames=60, seed=11, width=96, height=72, world=SMALL)
    a, b = SimSequence(cfg), SimSequence(cfg)
    for i in (0, 45):
        assert a.image(i, color=True).color.tobytes() == b.image(i, color=True).color.tobytes()
        assert a.scan(i).points.tobytes() == b.scan(i).points.tobytes()
    c = SimSequence(SimConfig(frames=60, seed=12, width=96, height=72, world=SMALL))
    assert a.image(45).gray.tobytes() != c.image(45).gray.tobytes()


def test_pose_rule_follows_the_criterion(seq: SimSequence) -> None:
    crit = LoopCriterion(radius=5.0, max_angle=30.0, exclude_s=20.0, overlap=None)
    tr = seq.trajectory
    xy = seq.positions()
    loops = loops_from_poses(xy, tr.yaw, tr.t, crit)
    assert loops == seq.ground_truth_loops(crit)
    assert any(loops)
    rng = np.random.default_rng(0)
    for i in rng.choice(len(loops), 60, replace=False):
        for j in range(len(loops)):
            true = (np.hypot(*(xy[i] - xy[j])) <= crit.radius and tr.t[j] <= tr.t[i] - crit.exclude_s
                    and np.cos(tr.yaw[i] - tr.yaw[j]) >= np.cos(np.radians(crit.max_angle)))
            assert (j in loops[i]) == true


def test_ground_truth_loops_are_the_radius_pairs_and_the_overlapping_views(seq: SimSequence) -> None:
    crit = LoopCriterion()
    tr = seq.trajectory
    xy = seq.positions()
    views = seq.facade_views(crit)
    loops = seq.ground_truth_loops(crit)
    pose = loops_from_poses(xy, tr.yaw, tr.t, crit)
    assert all(set(p) <= set(row) for p, row in zip(pose, loops))  # the 10 m radius pairs stay loops
    assert sum(map(len, loops)) > sum(map(len, pose))  # and farther views of the same facades join them
    rng = np.random.default_rng(1)
    cos_max = np.cos(np.radians(crit.max_angle))
    far_loops = 0
    for i in rng.choice(len(loops), 40, replace=False):
        for j in range(i):
            admissible = tr.t[j] <= tr.t[i] - crit.exclude_s and np.cos(tr.yaw[i] - tr.yaw[j]) >= cos_max
            near = np.hypot(*(xy[i] - xy[j])) <= crit.radius
            shared = view_overlap(views, i, j) >= crit.overlap
            assert (j in loops[i]) == (admissible and (near or shared)), (i, j)
            far_loops += admissible and shared and not near
    assert far_loops > 0


def test_facade_cells_are_what_the_renderer_shows(seq: SimSequence) -> None:
    """Every facade the camera's columns show within range lies in the cells the view sees."""
    from loopclosure.sim.raycast import cast

    crit = LoopCriterion()
    views = seq.facade_views(crit)
    walls = seq.world.walls
    first = np.concatenate([[0], np.cumsum(np.maximum(1, np.ceil(walls.length / crit.cell).astype(int)))])
    for i in (40, 200, 333):
        x, y, yaw = seq.trajectory.x[i], seq.trajectory.y[i], seq.trajectory.yaw[i]
        xn = (np.arange(640) + 0.5 - 320) / (seq.camera.focal_ratio * 640)  # the renderer's columns
        hits = cast(walls, np.array([x, y]), yaw - np.arctan(xn), crit.view_range, np.array([np.cos(yaw), np.sin(yaw)]))
        shown = hits.wall >= 0
        cells = first[hits.wall[shown]] + np.minimum(hits.u[shown] // crit.cell, first[hits.wall[shown] + 1]
                                                      - first[hits.wall[shown]] - 1).astype(int)
        seen = set(views.visible[i].indices.tolist())
        assert np.mean([c in seen for c in cells]) > 0.99
        assert len(seen - set(cells.tolist())) < 0.1 * len(seen)  # and little that no column shows
        assert views.samples[i].sum() == views.seen[i] and 20 <= views.seen[i] <= crit.rays


LONG = WorldParams(blocks_x=2, blocks_y=2, block_min=200.0, block_max=210.0)


def _drive_by(world: World, xy: list, yaw: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cameras at ``xy`` heading ``yaw``, a minute apart (so none is recent)."""
    return np.array(xy, float), np.array(yaw, float), 60.0 * np.arange(len(xy))


def test_a_view_of_the_same_facades_15_m_on_is_a_loop() -> None:
    world = World(0, LONG)
    crit = LoopCriterion()
    y = world.street_y[1] - 2.0  # eastbound in the right lane of a 200 m block
    x = world.street_x[0] + 70.0
    # earlier views at x, then later ones 5, 15, 30 m further on and 15 m behind
    xy, yaw, t = _drive_by(world, [(x, y), (x + 5, y), (x + 15, y), (x + 30, y), (x - 15, y)], [0.0] * 5)
    views = facade_views(world.walls, xy, yaw, 0.58, crit)
    loops = loops_from_views(views, xy, yaw, t, crit)
    assert 0 in loops[1]  # within the radius
    assert 0 in loops[2] and view_overlap(views, 2, 0) >= crit.overlap  # 15 m on: outside the radius, same facades
    assert 0 not in loops[3] and view_overlap(views, 3, 0) < 0.3  # 30 m on: a different stretch of street
    assert 0 not in loops[4]  # 15 m behind: its near facades are behind the earlier camera
    assert 0 not in loops_from_poses(xy, yaw, t, crit)[2]  # the pose rule alone misses the 15 m pair
    # the same spot seen the other way round is not a loop, however much facade both see
    xy2, yaw2, t2 = _drive_by(world, [(x, y), (x + 3, y + 4.0)], [0.0, np.pi])
    assert loops_from_views(facade_views(world.walls, xy2, yaw2, 0.58, crit), xy2, yaw2, t2, crit)[1] == []


def test_views_along_different_streets_are_not_loops() -> None:
    world = World(3, SMALL)
    crit = LoopCriterion()
    x = world.street_x[1] + 20.0
    # eastbound on two parallel streets a block apart: each sees its own face of the block between
    xy, yaw, t = _drive_by(world, [(x, world.street_y[1] - 2.0), (x, world.street_y[2] - 2.0),
                                   (x + 8.0, world.street_y[1] - 2.0)], [0.0, 0.0, 0.0])
    views = facade_views(world.walls, xy, yaw, 0.58, crit)
    assert np.hypot(*(xy[1] - xy[0])) < 2 * crit.view_range
    assert view_overlap(views, 1, 0) == 0.0 and view_overlap(views, 0, 1) == 0.0
    loops = loops_from_views(views, xy, yaw, t, crit)
    assert loops[1] == [] and loops[2] == [0]  # the second street is not a loop; 8 m on along the first is


def test_ground_truth_csv_ranges() -> None:
    assert format_ranges([3, 4, 5, 9, 11, 12]) == "3:5;9;11:12"
    assert format_ranges([]) == ""
    text = format_csv([[], [0], [0, 1]], ["a.png", "b.png", "c.png"], LoopCriterion())
    rows = [line for line in text.splitlines() if not line.startswith("#")]
    assert rows == ["img,index,loops", "a.png,0,", "b.png,1,0", "c.png,2,0:1"]
    from loopclosure.groundtruth.loops import parse_ranges

    assert parse_ranges("3:5;9;11:12") == [3, 4, 5, 9, 11, 12]


def test_appearance_changes_over_time_unless_disabled() -> None:
    moving = SimSequence(SimConfig(frames=1200, seed=2, width=64, height=48, world=SMALL))
    fixed = SimSequence(SimConfig(frames=1200, seed=2, width=64, height=48, world=SMALL, appearance_change=0.0))
    assert abs(moving.lighting(0).gain - moving.lighting(900).gain) > 0.01
    assert fixed.lighting(0) == fixed.lighting(900)


def test_facade_textures_have_corners_for_orb() -> None:
    import cv2

    tex = tx.facade(0, 1234, 2, 16.0, 14.0)
    orb = cv2.ORB_create(500)
    assert len(orb.detect(tex.levels[0], None)) > 300
    assert {tx.FACADE, tx.WINDOW}.issubset(set(np.unique(tex.labels).tolist()))


@pytest.mark.slow
def test_st_lucia_length_sequence_is_lazy() -> None:
    """21,815 frames (St Lucia's length) cost only a trajectory; any frame renders on demand."""
    s = SimSequence(SimConfig(frames=21815, seed=1, width=64, height=48))
    assert len(s) == 21815
    assert s.trajectory.x.nbytes < 1_000_000
    frame = s[21814]
    assert frame.image.shape == (48, 64) and frame.timestamp == pytest.approx(2181.4)
    start = time.perf_counter()
    loops = s.ground_truth_loops()  # rays only: nothing is rendered
    assert time.perf_counter() - start < 120
    assert sum(bool(r) for r in loops) > 1000
    pose = s.ground_truth_loops(LoopCriterion(overlap=None))
    assert all(set(p) <= set(row) for p, row in zip(pose, loops))
