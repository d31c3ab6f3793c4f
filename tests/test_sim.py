"""The synthetic world: geometry agrees between camera and LiDAR, motion is plausible, output is deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from loopclosure.sim import textures as tx
from loopclosure.sim.groundtruth import LoopCriterion, format_csv, format_ranges, loops_from_poses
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
    points = seq.scan(i).points[:, :3].astype(np.float64)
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
    assert np.all(np.isin(labels, [tx.FACADE, tx.WINDOW, tx.DOOR, tx.SIGN, tx.ROAD, tx.SIDEWALK, tx.MARKING]))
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
    # 6-DoF camera pose: rotation proper, optical axis along the heading, mounted at the camera height
    for i in (0, 150, 399):
        T = seq.camera_pose(i)
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        np.testing.assert_allclose(R[:2, 2], [np.cos(tr.yaw[i]), np.sin(tr.yaw[i])], atol=1e-12)
        assert np.isclose(T[2, 3], seq.camera.mount_height)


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


def test_ground_truth_loops_follow_the_criterion(seq: SimSequence) -> None:
    crit = LoopCriterion(radius=5.0, max_angle=30.0, exclude_s=20.0)
    tr = seq.trajectory
    xy = seq.positions()
    loops = loops_from_poses(xy, tr.yaw, tr.t, crit)
    assert any(loops)
    rng = np.random.default_rng(0)
    for i in rng.choice(len(loops), 60, replace=False):
        for j in range(len(loops)):
            true = (np.hypot(*(xy[i] - xy[j])) <= crit.radius and tr.t[j] <= tr.t[i] - crit.exclude_s
                    and np.cos(tr.yaw[i] - tr.yaw[j]) >= np.cos(np.radians(crit.max_angle)))
            assert (j in loops[i]) == true


def test_ground_truth_csv_ranges() -> None:
    assert format_ranges([3, 4, 5, 9, 11, 12]) == "3:5;9;11:12"
    assert format_ranges([]) == ""
    text = format_csv([[], [0], [0, 1]], ["a.png", "b.png", "c.png"], LoopCriterion())
    rows = [line for line in text.splitlines() if not line.startswith("#")]
    assert rows == ["img,index,loops", "a.png,0,", "b.png,1,0", "c.png,2,0:1"]
    from loopclosure.evaluation.groundtruth import parse_ranges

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
    loops = s.ground_truth_loops()
    assert sum(bool(r) for r in loops) > 1000
