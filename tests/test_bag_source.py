"""``bag:`` sources: ``loopclosure run`` on a bag of each format gives the loops of the same frames read
from a folder; the real RTAB-Map images through a bag; subsampling options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bag_helpers import cli, seconds, stamp_ns, write_image_bag, write_times


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A generated drive that revisits its streets, as a KITTI layout (camera only)."""
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence
    from loopclosure.sim.writer import write_sequence

    seq = SimSequence(SimConfig(frames=240, seed=1, width=160, height=120, world=DEMO_WORLD, drive=DEMO_DRIVE))
    out = tmp_path_factory.mktemp("drive")
    write_sequence(seq, out, color=False, lidar=False)
    return seq, out


def run_loops(source: str, out: Path) -> str:
    cli("run", source, "--out", str(out))
    return (out / "loops.txt").read_text()


@pytest.fixture(scope="module")
def folder_loops(drive, tmp_path_factory):
    """The reference: the drive's grey images as a plain folder, with the bag's stamps in times.txt."""
    seq, out = drive
    images = out / "sequences" / "00" / "image_0"
    folder = tmp_path_factory.mktemp("folder") / "images"
    folder.mkdir()
    for p in sorted(images.iterdir()):
        (folder / p.name).symlink_to(p)
    write_times(folder, [stamp_ns(t) for t in seq.trajectory.t])
    loops = run_loops(str(folder), tmp_path_factory.mktemp("run_folder"))
    assert sum(1 for line in loops.splitlines() if line.strip()) > 10, "the drive must close loops"
    return loops


@pytest.mark.parametrize("name, compressed", [("drive.bag", None), ("drive.db3", None), ("drive.mcap", "png")])
def test_run_on_a_bag_gives_the_loops_of_the_folder(drive, folder_loops, tmp_path, name, compressed):
    seq, _ = drive
    stamps = [stamp_ns(t) for t in seq.trajectory.t]
    bag = write_image_bag(tmp_path / name, (seq.image(i).gray for i in range(len(seq))), stamps,
                          topic="/cam/image" + ("/compressed" if compressed else ""), compressed=compressed)
    topic = "/cam/image/compressed" if compressed else "/cam/image"
    assert run_loops(f"bag:{bag}?image={topic}", tmp_path / "run") == folder_loops


def test_camera_info_gives_the_kitti_layouts_intrinsics(drive, tmp_path):
    """With CameraInfo, frames carry K, as the KITTI layout's calib.txt gives it: the same loops."""
    from loopclosure.datasets import open_source

    seq, out = drive
    stamps = [stamp_ns(t) for t in seq.trajectory.t]
    bag = write_image_bag(tmp_path / "drive.mcap", (seq.image(i).gray for i in range(len(seq))), stamps,
                          K=seq.camera.K)
    source = f"bag:{bag}?image=/camera/image_raw&info=/camera/camera_info"
    frame = open_source(source)[5]
    np.testing.assert_allclose(frame.camera, seq.camera.K)
    assert frame.timestamp == seconds(stamps[5])
    kitti = f"kitti:{out / 'sequences' / '00'}?camera=image_0&fps={seq.fps}"
    assert run_loops(source, tmp_path / "run_bag") == run_loops(kitti, tmp_path / "run_kitti")


def test_real_images_through_a_bag(rtabmap_samples, tmp_path):
    """The RTAB-Map JPEGs, as they are, in CompressedImage messages at 1 Hz: the folder's loops."""
    from loopclosure.io import list_images

    paths = list_images(rtabmap_samples / "samples")
    stamps = [stamp_ns(float(k)) for k in range(len(paths))]
    folder = tmp_path / "images"
    folder.mkdir()
    for p in paths:
        (folder / p.name).symlink_to(p)
    write_times(folder, stamps)
    bag = write_image_bag(tmp_path / "rtabmap.bag", (p.read_bytes() for p in paths), stamps,
                          topic="/camera/image/compressed")
    loops = run_loops(str(folder), tmp_path / "run_folder")
    assert sum(1 for line in loops.splitlines() if line.strip()) > 5
    assert run_loops(f"bag:{bag}?image=/camera/image/compressed", tmp_path / "run_bag") == loops


def test_real_images_as_raw_rgb8_in_a_ros2_bag(rtabmap_samples, tmp_path):
    """Decoded and stored as raw rgb8: the frames are the pixels of the files, in OpenCV's BGR order."""
    from loopclosure.datasets import open_source
    from loopclosure.io import list_images, read_image

    paths = list_images(rtabmap_samples / "samples")[:6]
    stamps = [stamp_ns(0.5 * k) for k in range(len(paths))]
    images = [read_image(p)[:, :, ::-1] for p in paths]  # BGR -> RGB
    bag = write_image_bag(tmp_path / "rgb.db3", images, stamps, encoding="rgb8")
    source = open_source(f"bag:{bag}?image=/camera/image_raw")
    assert len(source) == 6 and source.fps == pytest.approx(2.0)
    for k in (0, 5):
        np.testing.assert_array_equal(source[k].image, read_image(paths[k]))


def test_every_start_and_duration_pick_frames(tmp_path):
    from loopclosure.datasets import open_source

    frames = [np.full((24, 32), k, np.uint8) for k in range(30)]
    stamps = [stamp_ns(0.1 * k) for k in range(30)]  # 10 Hz, 3 s
    bag = write_image_bag(tmp_path / "ramp.mcap", frames, stamps)
    everything = open_source(f"bag:{bag}?image=/camera/image_raw")
    assert len(everything) == 30 and everything.fps == pytest.approx(10.0)
    every = open_source(f"bag:{bag}?image=/camera/image_raw&every=4")
    assert len(every) == 8 and every.fps == pytest.approx(2.5)
    assert [int(every[k].image[0, 0]) for k in range(len(every))] == list(range(0, 30, 4))
    part = open_source(f"bag:{bag}?image=/camera/image_raw&start=1&duration=0.5&every=2")
    assert [int(part[k].image[0, 0]) for k in range(len(part))] == [10, 12, 14]
    assert part[0].name == f"1600000001.{0:09d}" and part[0].timestamp == seconds(stamps[10])
    assert part.position(2) == "bag time 1.4 s"
    # going back re-reads from the start: random access gives the same frames as in order
    assert int(part[0].image[0, 0]) == 10


def test_ground_truth_from_the_bags_odometry_is_the_kitti_poses(tmp_path):
    """``--gt bag:...&gt=/ground_truth/odometry`` derives the loops as ``kitti:`` does from poses.txt."""
    from loopclosure.evaluation.groundtruth import load_ground_truth
    from loopclosure.sim.bag import write_bag
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence
    from loopclosure.sim.writer import write_sequence

    seq = SimSequence(SimConfig(frames=300, seed=1, width=32, height=24, world=DEMO_WORLD, drive=DEMO_DRIVE))
    write_sequence(seq, tmp_path / "kitti", color=False, lidar=False)
    bag = write_bag(seq, tmp_path / "drive.db3", color=False, lidar=False)
    options = "distance=8&angle=40&exclude=50"
    from_bag = load_ground_truth(f"bag:{bag}?image=/camera/image_raw&gt=/ground_truth/odometry&{options}")
    from_kitti = load_ground_truth(f"kitti:{tmp_path / 'kitti' / 'sequences' / '00'}?{options}")
    assert from_bag.n == from_kitti.n == 300
    assert (from_bag.matrix != from_kitti.matrix).nnz == 0 and from_bag.matrix.nnz > 50
