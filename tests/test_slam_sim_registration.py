"""Loop registration against the synthetic world's exact poses, and its degenerate cases.

The generated town's roads are near-planar over a scan's reach, so two scans' ground returns
form nearly the same rings around each sensor: a point-to-point ICP between them is pulled
towards zero translation whatever the truth. These tests pin the point-to-plane refinement that frees the registration from that
lock, the planarity test on target normals, and the rejection of a registration that the
scene leaves ambiguous (a street of parallel facades).
"""

from __future__ import annotations

import numpy as np
import pytest

from loopclosure_slam.constraints import (LoopConstraint, PlaneTarget, RegistrationParams, Rejection,
                                          ScanRegistration, scan_constraint)
from loopclosure_slam.geometry import invert, make_pose, pose_error, relative, transform_points

# revisits of the demo drive (seed 2): frames of the first lap and of the second, 0.7-1.8 m apart
# along the street, each seen both ways; measured accuracy is a few millimetres
REVISITS = [(19, 207), (172, 360), (81, 268)]
TOLERANCE_M = 0.05
TOLERANCE_DEG = 0.2


@pytest.fixture(scope="module")
def demo_drive():
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_SEED, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence

    from loopclosure.sim.lidar import Lidar

    # scans taken at an instant: what a deskewed scan would be with its motion known exactly
    return SimSequence(SimConfig(frames=400, seed=DEMO_SEED, world=DEMO_WORLD, drive=DEMO_DRIVE,
                                 lidar=Lidar(rolling=False)))


def _scan(seq, f):
    from kiss_icp.voxelization import voxel_down_sample

    return voxel_down_sample(seq.scan(f).points[:, :3].astype(np.float64), 0.5)  # as LoopCloser stores it


@pytest.mark.parametrize("fi,fj", REVISITS)
def test_revisit_recovers_the_true_relative_pose_from_a_zero_translation_seed(demo_drive, fi, fj):
    truth = relative(demo_drive.lidar_pose(fi), demo_drive.lidar_pose(fj))
    assert 0.5 < np.linalg.norm(truth[:3, 3]) < 2.0
    reg = ScanRegistration()
    seed = make_pose(truth[:3, :3])  # the image pair's rotation, no translation
    c = scan_constraint(0, 1, _scan(demo_drive, fi), _scan(demo_drive, fj), seed, reg, seed_is_visual=True)
    assert isinstance(c, LoopConstraint), c
    err_m, err_deg = pose_error(c.T_i_j, truth)
    assert err_m < TOLERANCE_M and err_deg < TOLERANCE_DEG, (err_m, err_deg)
    # the stated uncertainty covers the actual error (in each translation axis, 3 sigma)
    sigma = np.sqrt(np.diag(np.linalg.inv(c.information)))
    E = invert(truth) @ c.T_i_j
    assert np.all(np.abs(E[:3, 3]) < 3 * sigma[3:])


def test_kiss_stages_alone_are_ring_locked_on_a_plane(demo_drive):
    """The reason for the refinement: on a perfectly flat ground KISS-ICP's point-to-point stages
    end near zero translation; the world's cambered, kerbed ground frees them, the refinement
    holds either way."""
    from dataclasses import replace

    from loopclosure.sim.ground import GroundParams
    from loopclosure.sim.sequence import SimSequence

    flat_ground = GroundParams(relief=0.0, camber=0.0, kerb=0.0, sidewalk_slope=0.0, roughness=0.0)
    config = demo_drive.config
    flat = SimSequence(replace(config, world=replace(config.world, ground=flat_ground)))
    fi, fj = REVISITS[0]
    reg = ScanRegistration()
    for seq, locked in ((flat, True), (demo_drive, False)):
        truth = relative(seq.lidar_pose(fi), seq.lidar_pose(fj))
        T = make_pose(truth[:3, :3])
        for voxel, kernel in reg.params.stages_m:
            T = reg._align_all(_scan(seq, fi), _scan(seq, fj), [T], voxel, kernel)[0]
        assert (pose_error(T, truth)[0] > 0.5) == locked
        refined = reg.register(_scan(seq, fi), _scan(seq, fj), make_pose(truth[:3, :3]))
        assert pose_error(refined.T, truth)[0] < TOLERANCE_M


def test_a_line_of_points_has_no_plane_and_a_facade_does():
    rng = np.random.default_rng(0)
    # a pole, or the returns of one beam seen edge-on: the normal is any direction across the line
    line = np.column_stack([np.zeros(40), np.full(40, -30.0), np.linspace(0, 10, 40)]) + rng.normal(0, 0.01, (40, 3))
    gx, gz = np.meshgrid(np.arange(0, 10, 0.5), np.arange(0, 5, 0.5))
    wall = np.column_stack([gx.ravel(), np.full(gx.size, 8.0), gz.ravel()])
    target = PlaneTarget(np.vstack([line, wall]), RegistrationParams())
    assert not target.planar[:40].any()
    assert target.planar[40:].mean() > 0.9
    assert np.allclose(np.abs(target.normals[40:][target.planar[40:]] @ [0, 1, 0]), 1, atol=1e-6)


def test_featureless_street_is_rejected_as_ambiguous():
    """Two endless parallel facades and a flat road fix nothing along the street: seeds along
    the camera's direction end at different places, and the pair is rejected, not accepted."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-60, 60, 20000)
    side = np.where(rng.random(x.size) < 0.5, -8.0, 8.0)
    walls = np.column_stack([x, side, rng.uniform(-1.7, 10, x.size)])
    road = np.column_stack([rng.uniform(-60, 60, 20000), rng.uniform(-8, 8, 20000), np.full(20000, -1.73)])
    street = np.vstack([walls, road])
    truth = make_pose(t=[1.0, 0.0, 0.0])
    scan_j = transform_points(invert(truth), street[np.abs(street[:, 0] - 1.0) < 50])
    scan_i = street[np.abs(street[:, 0]) < 50]
    result = scan_constraint(0, 1, scan_i, scan_j, np.eye(4), ScanRegistration(), seed_is_visual=True,
                             direction=np.array([1.0, 0.0, 0.0]))
    assert isinstance(result, Rejection)
    assert "ambiguous" in result.reason
