"""The classic, non-physical synthetic-moiré pipeline: the speed yardstick for `moire render`.

This is the recipe the demoiréing datasets use to fake a phone photo of a screen, written the
way a user would write it with numpy and OpenCV:

- Liu, Shu, Wu, "Demoiréing of camera-captured screen images using deep convolutional neural
  network" (2018): the "shooting" simulation -- content resampled to RGB subpixels, a random
  projective warp, a camera blur, a Bayer CFA resampling with noise, and demosaicing;
- the same simulation as the demoiréing datasets use and cite it (see e.g. UniDemoiré, Yang
  et al., AAAI 2025).

Steps, for an output of W x H (default 4032 x 3024, a 12 MP phone photo):

1. a 1920 x 1080 solid content frame, value 235 in every channel;
2. 3x RGB subpixel expansion to 5760 x 3240: each screen pixel becomes a 3 x 3 block whose
   three columns carry R, G and B and whose bottom row is black (the black matrix);
3. a perspective warp (cv2.getPerspectiveTransform from the image corners to a quadrilateral a
   little outside the output frame; cv2.warpPerspective, INTER_LINEAR, output W x H);
4. the camera blur: cv2.GaussianBlur, sigma 0.7 px;
5. RGGB mosaic point sampling (R at even row / even column, G at the two mixed sites, B at
   odd / odd) into float32;
6. additive Gaussian noise, sigma 2 DN, from numpy's default_rng(0);
7. clip (after rounding) to uint8;
8. demosaic with cv2.cvtColor(COLOR_BayerBG2BGR) (OpenCV's "BG" code is an RGGB mosaic);
9. cv2.imwrite of one PNG (OpenCV's default compression).

Usage: classic_recipe.py OUT.png [W H]

It prints one line with the time of each step (inside the process; `cargo xtask yardstick`
measures the whole process, Python start-up and imports included).
"""

import sys
import time

T_START = time.perf_counter()

import cv2  # noqa: E402
import numpy as np  # noqa: E402

CONTENT_W, CONTENT_H = 1920, 1080
CONTENT_VALUE = 235
BLUR_SIGMA = 0.7
NOISE_SIGMA_DN = 2.0


def subpixel_expand(frame):
    """Each RGB pixel -> a 3 x 3 block: columns R, G, B; the bottom row black."""
    h, w, _ = frame.shape
    # Axes: screen row, row within the block, screen column, column within the block, channel.
    blocks = np.zeros((h, 3, w, 3, 3), np.uint8)
    for c in range(3):
        blocks[:, :2, :, c, c] = frame[:, None, :, c]
    return blocks.reshape(3 * h, 3 * w, 3)


def perspective_warp(img, out_w, out_h):
    """The screen image onto a quadrilateral a little outside the W x H frame."""
    h, w = img.shape[:2]
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32(
        [
            [-300, -250],
            [out_w + 260, -180],
            [out_w + 330, out_h + 240],
            [-280, out_h + 300],
        ]
    )
    m = cv2.getPerspectiveTransform(src, dst)
    return cv2.warpPerspective(img, m, (out_w, out_h), flags=cv2.INTER_LINEAR)


def rggb_mosaic(rgb):
    """Point-samples an RGB image on an RGGB Bayer grid, as float32."""
    h, w = rgb.shape[:2]
    raw = np.empty((h, w), np.float32)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 0]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 1]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 1]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return raw


def main(argv):
    if len(argv) not in (2, 4):
        sys.exit("usage: classic_recipe.py OUT.png [W H]")
    out = argv[1]
    out_w, out_h = (int(argv[2]), int(argv[3])) if len(argv) == 4 else (4032, 3024)
    steps = [("imports", time.perf_counter() - T_START)]

    def step(name, t0):
        steps.append((name, time.perf_counter() - t0))
        return time.perf_counter()

    t = time.perf_counter()
    frame = np.full((CONTENT_H, CONTENT_W, 3), CONTENT_VALUE, np.uint8)  # RGB
    screen = subpixel_expand(frame)
    t = step("subpixels", t)
    warped = perspective_warp(screen, out_w, out_h)
    t = step("warp", t)
    blurred = cv2.GaussianBlur(warped, (0, 0), BLUR_SIGMA)
    t = step("blur", t)
    raw = rggb_mosaic(blurred)
    t = step("mosaic", t)
    rng = np.random.default_rng(0)
    raw += rng.normal(0.0, NOISE_SIGMA_DN, raw.shape)
    mosaic = np.clip(np.rint(raw), 0, 255).astype(np.uint8)
    t = step("noise+clip", t)
    bgr = cv2.cvtColor(mosaic, cv2.COLOR_BayerBG2BGR)
    t = step("demosaic", t)
    if not cv2.imwrite(out, bgr):
        sys.exit(f"cannot write {out}")
    step("png", t)
    total = time.perf_counter() - T_START
    print(
        f"classic recipe: {out_w} x {out_h} -> {out} in {total:.2f} s ("
        + ", ".join(f"{n} {s:.2f}" for n, s in steps)
        + f"); numpy {np.__version__}, opencv {cv2.__version__}"
    )


if __name__ == "__main__":
    main(sys.argv)
