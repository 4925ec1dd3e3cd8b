"""OpenCV's own ArUco/ChArUco pipeline (the reference mapper's calls) on the comparison set.

Input: a folder written by `cargo run -p hotspot-scene --release --bin write_comparison_set -- DIR`
(photographs, corners_truth.csv, targets_truth.csv, camera.csv).
Output (stdout): tests/fixtures/opencv/comparison.csv — per photograph what OpenCV found and
how far its corners and target positions are from the truth. hotspot's test renders the same
photographs and checks its own side against these numbers.

    python3 tests/independent/opencv_charuco.py DIR > tests/fixtures/opencv/comparison.csv

Needs numpy and opencv-python (4.7 or later); the test suite does not run this.
"""
import csv
import sys
from collections import defaultdict

import cv2
import numpy as np

folder = sys.argv[1]
with open(f"{folder}/camera.csv") as f:
    row = next(csv.DictReader(f))
K = np.array([[float(row["fx"]), 0, float(row["cx"])], [0, float(row["fy"]), float(row["cy"])], [0, 0, 1]])
dist = np.array([float(v) for v in row["k"].split()])

corner_truth = defaultdict(dict)
with open(f"{folder}/corners_truth.csv") as f:
    for r in csv.DictReader(f):
        corner_truth[r["image"]][int(r["id"])] = (float(r["u"]), float(r["v"]))
target_truth = defaultdict(dict)
with open(f"{folder}/targets_truth.csv") as f:
    for r in csv.DictReader(f):
        target_truth[r["image"]][int(r["id"])] = np.array([float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])])

dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_1000)
board = cv2.aruco.CharucoBoard((15, 20), 12.0, 8.82, dictionary)
params = cv2.aruco.DetectorParameters()
params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
detector = cv2.aruco.ArucoDetector(dictionary, params)
charuco = cv2.aruco.CharucoDetector(board, cv2.aruco.CharucoParameters(), params)
board_points = board.getChessboardCorners()
# OpenCV's board frame must be the one the truth is in: x right, y down from the top-left.
assert np.allclose(board_points[0], [12, 12, 0]) and np.allclose(board_points[1], [24, 12, 0]), board_points[:2]

half = 24.93 / 2
# IPPE_SQUARE's required corner order (y up in the marker's frame; the centre is the same).
square = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])

out = csv.writer(sys.stdout, lineterminator="\n")
target_corner_truth = defaultdict(dict)
with open(f"{folder}/target_corners_truth.csv") as f:
    for r in csv.DictReader(f):
        target_corner_truth[r["image"]].setdefault(int(r["id"]), [None] * 4)[int(r["corner"])] = (float(r["u"]), float(r["v"]))

# OpenCV up to 4.13 returns ChArUco corners shifted by +0.5 px in x and y (opencv/opencv
# issue #25539, fixed by pull request #28380), and on these photographs its AprilTag marker
# corners sit +0.48 px off in both too. Corners are recorded as returned (corner_rms_px)
# and with the half pixel removed (the *_fixed_px columns); poses use the fixed corners,
# so hotspot is compared with OpenCV at its best.
out.writerow(["image", "board_markers", "targets", "corners", "corner_rms_px", "corner_rms_fixed_px",
              "target_corner_rms_fixed_px", "origin_error_mm", "raft_error_mm"])
for name in sorted(corner_truth):
    image = cv2.imread(f"{folder}/{name}", cv2.IMREAD_GRAYSCALE)
    corners, ids, _ = detector.detectMarkers(image)
    ids = [] if ids is None else ids.flatten().tolist()
    board_markers = sum(1 for i in ids if i < 150)
    targets = sum(1 for i in ids if i in (998, 999))
    ch_corners, ch_ids, _, _ = charuco.detectBoard(image)
    ch_ids = [] if ch_ids is None else ch_ids.flatten().tolist()
    def rms_against_truth(points):
        errors = [np.subtract(points[k][0], corner_truth[name][i]) for k, i in enumerate(ch_ids) if i in corner_truth[name]]
        return float(np.sqrt(np.mean([e @ e for e in errors]))) if errors else float("nan")

    fixed = ch_corners - 0.5
    rms, rms_fixed = rms_against_truth(ch_corners), rms_against_truth(fixed)
    ok, rvec, tvec = cv2.solvePnP(board_points[ch_ids], fixed, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    R, _ = cv2.Rodrigues(rvec)
    position_error = {}
    target_errors = []
    for k, i in enumerate(ids):
        if i not in (998, 999):
            continue
        quad = corners[k][0] - 0.5
        target_errors.extend(quad - np.array(target_corner_truth[name][i]))
        _, mr, mt = cv2.solvePnP(square, quad, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        in_board = R.T @ (mt.flatten() - tvec.flatten())
        e = in_board - target_truth[name][i]
        position_error[i] = float(np.hypot(e[0], e[1]))
    out.writerow([
        name, board_markers, targets, len(ch_ids), f"{rms:.4f}", f"{rms_fixed:.4f}",
        f"{float(np.sqrt(np.mean([e @ e for e in target_errors]))):.4f}",
        f"{position_error.get(998, float('nan')):.4f}", f"{position_error.get(999, float('nan')):.4f}",
    ])
