"""The world's ground, street furniture and LiDAR behave as real roads and sensors do."""

from __future__ import annotations

import numpy as np
import pytest

from loopclosure.sim import textures as tx
from loopclosure.sim.ground import Ground, GroundParams
from loopclosure.sim.lidar import LIDAR_MODELS, Calibration, Lidar, scan, scan_times
from loopclosure.sim.props import CAR, POLE
from loopclosure.sim.sequence import SimConfig, SimSequence
from loopclosure.sim.world import World, WorldParams

SMALL = WorldParams(blocks_x=3, blocks_y=3, block_min=30.0, block_max=45.0)


@pytest.fixture(scope="module")
def seq() -> SimSequence:
    return SimSequence(SimConfig(frames=200, seed=4, width=160, height=120, world=SMALL))


def test_road_is_cambered_between_raised_kerbs() -> None:
    g = Ground(GroundParams(relief=0.0, roughness=0.0), np.array([0.0, 100.0]), np.array([0.0, 100.0]), 5.0, seed=1)
    along = np.full(5, 50.0)
    across = np.array([0.0, 2.5, 4.9, 5.1, 7.0])  # crown, lane, gutter, sidewalk, near the facade
    h = g.height(across, along)
    assert h[0] > h[1] > h[2]  # the crown drains to the gutters
    assert h[2] == pytest.approx(-0.02 * 4.9)
    assert h[3] - h[2] == pytest.approx(0.14, abs=0.01)  # the kerb
    assert h[4] > h[3]  # the sidewalk rises towards the buildings


def test_terrain_rolls_at_road_grades_and_the_raster_agrees() -> None:
    world = World(3)
    g = world.ground
    x = np.linspace(world.street_x[0], world.street_x[-1], 2000)
    y = np.full_like(x, world.street_y[1])  # along a street's crown
    h = g.height(x, y)
    grade = np.abs(np.diff(h)) / np.diff(x)
    assert np.ptp(h) > 0.5  # not a plane
    assert np.percentile(grade, 99) < 0.06  # city streets, not ramps
    np.testing.assert_allclose(g.sample(x, y), h, atol=0.01)


def test_vehicle_pitches_up_a_slope_and_rolls_on_the_camber(seq: SimSequence) -> None:
    tr = seq.trajectory
    z, pitch, roll = seq.world.ground.vehicle(tr.x, tr.y, tr.yaw)
    ahead = seq.world.ground.height(tr.x + 5 * np.cos(tr.yaw), tr.y + 5 * np.sin(tr.yaw))
    behind = seq.world.ground.height(tr.x - 5 * np.cos(tr.yaw), tr.y - 5 * np.sin(tr.yaw))
    straight = np.abs(np.gradient(tr.yaw)) < 1e-3  # in corners the wheels cross the camber and kerbs
    steep = (np.abs(ahead - behind) > 0.1) & straight
    assert steep.sum() > 10
    assert np.mean(np.sign(pitch[steep]) == np.sign((ahead - behind)[steep])) > 0.95
    # driving on the right of the crown the road falls away to the right: the left side is up
    assert np.median(np.degrees(roll)) == pytest.approx(np.degrees(np.arctan(0.02)), abs=0.5)
    T = seq.body_pose(50)
    assert T[2, 3] == pytest.approx(z[50])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_every_street_side_has_lamp_posts_and_props_stay_off_the_lane(seq: SimSequence) -> None:
    props = seq.world.props
    kinds = props.face[::4]
    assert (kinds == POLE).sum() > 20 and (kinds == CAR).sum() > 0
    mids = np.stack([props.p0[::4], props.p0[2::4]], axis=1).mean(axis=1)  # box centres
    path = seq.positions()
    nearest = np.min(np.linalg.norm(path[:, None, :] - mids[None, :, :], axis=2), axis=0)
    assert nearest.min() > 1.5  # nothing stands where the vehicle drives


def test_lidar_ground_points_lie_on_the_ground_and_props_return(seq: SimSequence) -> None:
    quiet = Lidar(range_noise=0.0, dropout=0.0, elevation_error_deg=0.0, range_offset_error=0.0, canopy_depth=0.0)
    i = 60
    pose = seq.lidar_pose(i)
    s = scan(seq.world, quiet, pose, rng=None)
    world_points = s.points[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    ground = s.labels == tx.ROAD
    assert ground.sum() > 1000
    residual = world_points[ground, 2] - seq.world.ground.height(world_points[ground, 0], world_points[ground, 1])
    assert np.percentile(np.abs(residual), 95) < 0.02
    assert (s.labels == tx.PROP).sum() > 50


def test_beam_patterns_are_the_sensors_data_sheets() -> None:
    hdl = np.array(LIDAR_MODELS["hdl64"])
    assert hdl.size == 64 and hdl.max() == pytest.approx(2.0) and hdl.min() == pytest.approx(-24.33)
    vlp = np.array(LIDAR_MODELS["vlp16"])
    assert vlp.size == 16 and vlp.max() == 15 and vlp.min() == -15 and np.all(np.diff(vlp) == -2)
    assert Lidar(model="vlp16").noise == 0.03
    with pytest.raises(ValueError, match="unknown LiDAR model 'hdl128'"):
        Lidar(model="hdl128")


def test_a_moving_scan_is_skewed_as_kiss_icp_deskews_it(seq: SimSequence) -> None:
    """Points taken over the revolution, moved into the sensor frame at its end by KISS-ICP's own
    deskewing with the true motion, fall where an instantaneous scan's are."""
    from kiss_icp.preprocess import Preprocessor

    quiet = Lidar(range_noise=0.0, dropout=0.0, elevation_error_deg=0.0, range_offset_error=0.0, canopy_depth=0.0)
    i = 100
    pose = seq.lidar_pose(i)
    moving = scan(seq.world, quiet, pose, velocity=seq.lidar_velocity(i))
    still = scan(seq.world, quiet, pose)
    gap = np.abs(moving.times - scan_times(np.arctan2(still.points[:, 1], still.points[:, 0])))
    assert np.minimum(gap, 1 - gap).max() < 0.01  # straight behind is both the start and the end
    skew = np.linalg.norm(moving.points[:, :3] - still.points[:, :3], axis=1)
    assert np.median(skew) > 0.1  # the vehicle moves about a metre a revolution
    frame_motion = np.linalg.inv(seq.lidar_pose(i - 1)) @ pose
    deskewed = Preprocessor(100.0, 0.0, True, 1).preprocess(moving.points[:, :3].astype(np.float64), moving.times,
                                                            frame_motion)
    error = np.linalg.norm(deskewed - still.points[:, :3], axis=1)
    assert np.median(error) < 0.02


def test_calibration_errors_are_the_sensors_own(seq: SimSequence) -> None:
    lidar = Lidar()
    a = Calibration.draw(lidar, np.random.default_rng(1))
    b = Calibration.draw(lidar, np.random.default_rng(1))
    np.testing.assert_array_equal(a.elevation, b.elevation)
    assert np.degrees(a.elevation).std() == pytest.approx(lidar.elevation_error_deg, rel=0.4)
    pose = seq.lidar_pose(30)
    none = Calibration(np.zeros(64), np.zeros(64))
    np.testing.assert_allclose(scan(seq.world, lidar, pose, np.random.default_rng(5), none).points,
                               scan(seq.world, lidar, pose, np.random.default_rng(5)).points, atol=1e-4)


def test_the_camera_tilts_with_the_vehicle(seq: SimSequence) -> None:
    i = int(np.argmax(np.abs(seq._pitch)))
    pitch = float(seq._pitch[i])
    assert abs(pitch) > np.radians(0.3)
    tilted = seq.image(i)
    sky = (tilted.labels == tx.SKY).mean(axis=1)
    level = np.zeros_like(seq._pitch)
    seq_level_pitch, seq._pitch = seq._pitch, level
    try:
        flat = seq.image(i)
    finally:
        seq._pitch = seq_level_pitch
    sky_flat = (flat.labels == tx.SKY).mean(axis=1)
    # nose up shows more sky: the horizon moves down the image by about fx * tan(pitch) rows
    shift = seq.camera.fx * np.tan(pitch)
    assert np.sign(sky.sum() - sky_flat.sum()) == np.sign(pitch)
    assert abs((sky.sum() - sky_flat.sum()) - shift * np.mean(sky_flat > 0)) < max(2.0, 0.5 * abs(shift))


def test_sim_names_an_unknown_lidar_model(tmp_path, capsys) -> None:
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["sim", "--frames", "3", "--out", str(tmp_path / "s"), "--lidar-model", "hdl128"])
    assert exc.value.code != 0
    assert "--lidar-model 'hdl128' is not one of: hdl64, vlp16" in capsys.readouterr().err
    assert not (tmp_path / "s" / "world.json").exists()


def test_a_written_sequence_says_its_scans_are_skewed_and_a_bag_stamps_points(tmp_path) -> None:
    from loopclosure.cli import main
    from loopclosure_slam.kitti import open_sequence
    from loopclosure_slam.sources import open_sensors

    with pytest.raises(SystemExit) as exc:
        main(["sim", "--frames", "4", "--size", "64x48", "--out", str(tmp_path / "s"), "--bag", str(tmp_path / "s.mcap"),
              "--lidar-model", "vlp16"])
    assert exc.value.code == 0
    assert open_sequence(tmp_path / "s").skewed_scans
    bag = open_sensors(f"bag:{tmp_path / 's.mcap'}?image=/camera/image_raw&points=/velodyne_points&info=/camera/camera_info")
    assert bag.skewed_scans
    assert np.degrees(np.arctan2(bag.scan(2)[:, 2], np.hypot(*bag.scan(2)[:, :2].T))).max() > 13  # VLP-16's +15 deg


def test_slam_deskews_the_scans_a_source_says_are_raw(tmp_path) -> None:
    from dataclasses import replace

    from loopclosure_slam.pipeline import SlamParams, run_sequence
    from loopclosure_slam.sources import SimSource

    seq = SimSequence(SimConfig(frames=4, seed=2, width=64, height=48, world=SMALL,
                                lidar=Lidar(model="uniform", beams=16, azimuths=256)))
    assert run_sequence(SimSource(seq), tmp_path / "a", SlamParams()).summary["deskew"] is True
    assert run_sequence(SimSource(seq), tmp_path / "b", SlamParams(deskew=False)).summary["deskew"] is False
    still = SimSequence(replace(seq.config, lidar=replace(seq.config.lidar, rolling=False)))
    assert run_sequence(SimSource(still), tmp_path / "c", SlamParams()).summary["deskew"] is False
