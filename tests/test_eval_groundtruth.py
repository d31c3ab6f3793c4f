"""Ground-truth readers and writers, on every published file in ../shared/data/gt_loops and on synthetic data."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io
import scipy.sparse as sp

from loopclosure.errors import InputError
from loopclosure.evaluation.groundtruth import load_ground_truth
from loopclosure.groundtruth.loops import GroundTruth, format_ranges, parse_ranges, write_loops_csv, write_loops_txt
from loopclosure.groundtruth.poses import ground_truth_from_poses

# file -> (images, positives below the diagonal, query rows with loops), as the files hold them
PUBLISHED = {
    "htmap_mat/groundtruth_CC.mat": (1237, 6965, 561),
    "htmap_mat/groundtruth_NC.mat": (1073, 3758, 500),
    "htmap_mat/groundtruth_KITTI00.mat": (4541, 3938, 825),
    "htmap_mat/groundtruth_KITTI05.mat": (2761, 6738, 629),
    "htmap_mat/groundtruth_KITTI06.mat": (1101, 1197, 269),
    "htmap_gt_loops_csv/loops_cc.csv": (1237, 7065, 561),
    "htmap_gt_loops_csv/loops_k00.csv": (4541, None, 825),
    "htmap_gt_loops_csv/loops_k05.csv": (2761, None, 629),
    "htmap_gt_loops_csv/loops_k06.csv": (1101, None, 269),
    "knzhang/GT/Lip6IndoorGroundTruth.mat": (388, 884, 220),
    "knzhang/GT/Lip6OutdoorGroundTruth.mat": (1063, 3704, 603),
    "knzhang/GT/NewCollegeGroundTruth.mat": (2146, 14832, 853),
    "knzhang/GT/city_GT_final.mat": (1237, 8321, 551),
    "knzhang/GT/groundTruth_KITTI00.mat": (4541, 31922, 788),
    "knzhang/GT/groundTruth_KITTI_05.mat": (2761, 10558, 415),
    "knzhang/GT/kitti02GroundTruth.mat": (4661, 4037, 321),
    "knzhang/GT/kitti06GroundTruth.mat": (1101, 3287, 272),
    "knzhang/GT/malaga_GT_final.mat": (3474, 34828, 722),
    "knzhang/GT/newcollege_GT.mat": (2624, 46753, 1333),  # stored upper triangular
    "knzhang/GT/100909_1210_GT_labeled.mat": (3851, 57809, 2155),
    "knzhang/GT/100909_1410_GT_labeled.mat": (4179, 80337, 2489),
    "knzhang/GT/180809_1545_GT_labeled.mat": (4287, 67873, 2376),
    "knzhang/GT/190809_0845_GT_labeled.mat": (4363, 66154, 2323),
}
LARGE = {  # hundreds of MB once decompressed
    "htmap_mat/groundtruth_StLucia.mat": (21815, 1204063, 12256),
    "htmap_gt_loops_csv/loops_sl.csv": (21815, None, 12256),
    "knzhang/GT/new_GT_biccoca.mat": (26335, 254055, None),
}


@pytest.fixture(scope="module")
def gt_loops(shared_data: Path) -> Path:
    path = shared_data / "gt_loops"
    if not path.is_dir():
        pytest.skip(f"ground-truth files not found at {path}")
    return path


def _check(path: Path, expected):
    n, positives, rows = expected
    gt = load_ground_truth(path)
    assert gt.n == n
    if positives is not None:
        assert gt.positives == positives
    if rows is not None:
        assert gt.queries_with_loops() == rows
    assert sp.triu(gt.matrix).nnz == 0  # every loop closes with an earlier image
    return gt


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_every_published_ground_truth_loads(gt_loops, name):
    _check(gt_loops / name, PUBLISHED[name])


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(LARGE))
def test_large_published_ground_truths_load(gt_loops, name):
    _check(gt_loops / name, LARGE[name])


def test_every_file_in_gt_loops_is_covered(gt_loops):
    files = {str(p.relative_to(gt_loops)) for p in gt_loops.rglob("*") if p.suffix in (".mat", ".csv")}
    assert files == set(PUBLISHED) | set(LARGE)


def test_corrected_csv_agrees_with_the_htmap_matrix_on_the_queries(gt_loops):
    csv = load_ground_truth(gt_loops / "htmap_gt_loops_csv/loops_k00.csv")
    mat = load_ground_truth(gt_loops / "htmap_mat/groundtruth_KITTI00.mat")
    assert csv.n == mat.n
    assert np.array_equal(np.diff(csv.matrix.indptr) > 0, np.diff(mat.matrix.indptr) > 0)


def test_rtabmap_bmp(rtabmap_samples):
    gt = load_ground_truth(rtabmap_samples / "samples_GT.bmp")
    assert (gt.n, gt.positives) == (84, 228)


def test_ranges_round_trip():
    assert parse_ranges("3:5;9; 11:12") == [3, 4, 5, 9, 11, 12]
    assert format_ranges([12, 3, 4, 5, 9, 11]) == "3:5;9;11:12"
    assert parse_ranges("") == []
    with pytest.raises(InputError, match="bad range"):
        parse_ranges("3-5", "x.csv:4")


def test_writers_round_trip(tmp_path):
    rows = [[], [], [], [0, 1], [], [1, 2, 3], [0]]
    gt = GroundTruth.from_rows(rows, 7)
    write_loops_csv(gt, tmp_path / "gt.csv", names=[f"{i:04d}.png" for i in range(7)], comments=["test"])
    text = (tmp_path / "gt.csv").read_text()
    assert "0005.png,5,1:3" in text and text.startswith("# test\nimg,index,loops\n")
    write_loops_txt(gt, tmp_path / "gt.txt")
    for name in ("gt.csv", "gt.txt"):
        back = load_ground_truth(tmp_path / name)
        assert back.rows() == gt.rows()


def test_matrices_in_either_orientation_and_named_variables(tmp_path):
    m = np.zeros((6, 6), np.uint8)
    m[1, 4] = 1  # upper triangle: image 4 revisits image 1
    m[5, 0] = 1
    scipy.io.savemat(tmp_path / "a.mat", {"GT": m, "other": np.ones((2, 3))})
    gt = load_ground_truth(tmp_path / "a.mat")
    assert gt.matches(4).tolist() == [1] and gt.matches(5).tolist() == [0]
    scipy.io.savemat(tmp_path / "b.mat", {"x": m, "y": m})
    with pytest.raises(InputError, match="var=truth"):
        load_ground_truth(tmp_path / "b.mat")
    assert load_ground_truth(f"{tmp_path / 'b.mat'}?var=y").positives == 2
    image = np.zeros((6, 6), np.uint8)
    image[3, 1] = 255
    cv2.imwrite(str(tmp_path / "g.bmp"), image)
    assert load_ground_truth(tmp_path / "g.bmp").matches(3).tolist() == [1]


def test_subsampling_keeps_pairs_between_kept_images():
    gt = GroundTruth.from_rows([[], [], [], [], [0], [], [2], [1]], 8)
    kept = gt.subsample([0, 2, 4, 6])
    assert kept.rows() == [[], [], [0], [1]]


def test_bad_specs_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_ground_truth(tmp_path / "missing.csv")
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(InputError, match="unknown ground-truth format"):
        load_ground_truth(tmp_path / "x.json")
    with pytest.raises(InputError, match="unknown option"):
        (tmp_path / "g.txt").write_text("\n1\n")
        load_ground_truth(f"{tmp_path / 'g.txt'}?colour=red")


def test_ground_truth_from_poses_distance_angle_and_recent_frames():
    t = np.linspace(0, 4 * np.pi, 200, endpoint=False)  # two laps of a 20 m circle
    pos = np.stack([10 * np.cos(t), 10 * np.sin(t), np.zeros_like(t)], axis=1)
    forward = np.stack([-np.sin(t), np.cos(t), np.zeros_like(t)], axis=1)
    gt = ground_truth_from_poses(pos, forward, distance=1.0, exclude=50)
    assert gt.matches(150).tolist() == [49, 50, 51]  # one lap (100 frames) back, 0.63 m per frame
    assert gt.matches(60).tolist() == []  # 50+ frames back is the far side of the circle
    backwards = ground_truth_from_poses(pos, np.where(np.arange(200)[:, None] >= 100, -forward, forward),
                                        distance=1.0, angle=90, exclude=50)
    # driven the other way round, the second lap sees other views; only the seam of each lap remains
    assert backwards.positives == 2
    assert backwards.matches(99).tolist() == [0] and backwards.matches(199).tolist() == [100]


def test_nordland_two_season_ground_truth(shared_data):
    root = shared_data / "nordland_64x32"
    if not root.is_dir():
        pytest.skip(f"Nordland not found at {root}")
    gt = load_ground_truth(f"nordland:{root}?step=100&tolerance=1")
    m = gt.n // 2
    assert gt.n == 2 * 36
    assert gt.matches(m + 5).tolist() == [4, 5, 6]
    assert gt.matches(m).tolist() == [0, 1] and gt.matches(3).tolist() == []


def test_kitti_ground_truth_from_its_poses(shared_data):
    seq = shared_data / "kitti07_image0_0-159"
    poses = shared_data / "kitti_gt_poses" / "07_with_time.txt"
    if not seq.is_dir() or not poses.is_file():
        pytest.skip("KITTI 07 sample not found")
    gt = load_ground_truth(f"kitti:{seq}?poses={poses}&distance=5&exclude=20")
    assert gt.n == 160
    direct = ground_truth_from_poses(np.loadtxt(poses)[:160, 1:].reshape(-1, 3, 4)[:, :, 3], distance=5, exclude=20)
    assert gt.rows() == direct.rows()
    full = load_ground_truth(f"poses:{shared_data / 'kitti_gt_poses' / '00.txt'}?distance=5&exclude=100")
    assert full.n == 4541 and full.queries_with_loops() > 700
