#!/usr/bin/env python3
"""OpenCV's ArUco detector + solvePnP as an external estimator of `moire bench` / `moire ranges`.

    moire bench --out DIR --external \
        'opencv-aruco=python3 scenes/aruco_opencv.py {photo} {camera} {screen} {content}'

Needs Python >= 3.11 (tomllib), numpy and OpenCV >= 4.7 (`pip install numpy
opencv-python-headless`). Reads the photo and the device files the bench writes (camera.toml,
screen.toml: the `moire estimate --camera FILE` format) and prints one JSON object on stdout in
the `moire estimate --json` convention:

- `position_mm`: camera optical centre relative to the virtual origin (where the optical axis
  meets the screen plane), screen axes (X right, Y up, Z out of the screen), mm;
- `axes`: `u` camera right, `v` camera up, `w` from the screen toward the camera, unit vectors
  in screen axes;
- `distance_mm`: optical centre -> virtual origin.

Photos of other content than `aruco[:ID[:M]]` are `{"skipped": ...}`; a marker that is not
found is `{"error": ...}`. The marker is a DICT_4X4_50 marker of M screen pixels per module
(6 x 6 modules with its border), centred on the screen as moire shows it
(`moire_model::targets::aruco_origin_px`); the intrinsics are the camera's published ones
(principal point at the image centre, no distortion), with the thin-lens image distance for
the estimated distance (three rounds), as the built-in `aruco-pnp` does.
"""

import json
import sys
import tomllib

MODULES = 6  # 4 x 4 data modules and a one-module black border


def say(obj):
    print(json.dumps(obj))
    return 0


def main(argv):
    if len(argv) != 5:
        return say({"error": "usage: aruco_opencv.py PHOTO CAMERA.toml SCREEN.toml CONTENT"})
    photo, camera_path, screen_path, content = argv[1:]
    kind, *rest = content.split(":")
    if kind != "aruco":
        return say({"skipped": f"the screen shows `{content}`, not an ArUco marker"})
    marker_id = int(rest[0]) if len(rest) > 0 else 0
    module_px = int(rest[1]) if len(rest) > 1 else 48

    import cv2  # imported late: a skipped photo needs no OpenCV
    import numpy as np

    with open(camera_path, "rb") as f:
        cam = tomllib.load(f)
    with open(screen_path, "rb") as f:
        scr = tomllib.load(f)
    img = cv2.imread(photo, cv2.IMREAD_GRAYSCALE)
    if img is None:
        return say({"error": f"cannot read {photo}"})

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary, params).detectMarkers(img)
    found = [] if ids is None else [c.reshape(4, 2) for c, i in zip(corners, ids.ravel()) if i == marker_id]
    if not found:
        n = 0 if ids is None else len(ids)
        return say({"error": f"marker {marker_id} not found ({n} other markers decoded)"})
    image_pts = max(found, key=lambda q: cv2.contourArea(q.astype(np.float32))).astype(np.float64)

    # The marker's outer corners on the screen (mm, Z = 0), OpenCV's order: top-left,
    # top-right, bottom-right, bottom-left as displayed.
    pitch_mm = scr["pitch_um"] * 1e-3
    width, height = scr["resolution_px"]
    side = MODULES * module_px
    i0, j0 = (width - side) // 2, (height - side) // 2

    def screen_point(i, j):
        return [(i - width / 2) * pitch_mm, (height / 2 - j) * pitch_mm, 0.0]

    board = np.array(
        [screen_point(i0, j0), screen_point(i0 + side, j0),
         screen_point(i0 + side, j0 + side), screen_point(i0, j0 + side)]
    )

    f_mm = cam["focal_length_mm"]
    pixel_mm = cam["pixel_pitch_um"] * cam.get("binning", 1) * 1e-3
    h, w = img.shape
    cx, cy = (w - 1) / 2, (h - 1) / 2
    f_px = f_mm / pixel_mm
    for _ in range(3):
        k = np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1]], dtype=np.float64)
        ok, rvec, tvec = cv2.solvePnP(board, image_pts, k, None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return say({"error": "solvePnP failed"})
        rvec, tvec = cv2.solvePnPRefineLM(board, image_pts, k, None, rvec, tvec)
        r, _ = cv2.Rodrigues(rvec)
        centre = -r.T @ tvec.ravel()
        axis = r.T @ np.array([0.0, 0.0, 1.0])
        if abs(axis[2]) < 1e-9:
            return say({"error": "optical axis parallel to the screen"})
        origin = centre - axis * (centre[2] / axis[2])
        d = float(np.linalg.norm(centre - origin))
        if not d > f_mm:
            return say({"error": f"degenerate pose: distance {d} mm"})
        f_px = f_mm * d / (d - f_mm) / pixel_mm  # focused on the screen: thin-lens image distance
    return say(
        {
            "position_mm": (centre - origin).tolist(),
            "axes": {
                "u": (r.T @ np.array([1.0, 0.0, 0.0])).tolist(),
                "v": (-(r.T @ np.array([0.0, 1.0, 0.0]))).tolist(),
                "w": (-(r.T @ np.array([0.0, 0.0, 1.0]))).tolist(),
            },
            "distance_mm": d,
        }
    )


if __name__ == "__main__":
    sys.exit(main(sys.argv))
