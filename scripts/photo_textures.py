#!/usr/bin/env python3
"""Writes the photograph textures the survey scripts simulate over into OUT:
scikit-image's gravel, moon, grass and brick, and `mixed.png`, a 2 x 2 mosaic of the
four.

    python3 scripts/photo_textures.py OUT

Needs numpy, scikit-image and opencv-python.
"""

import pathlib
import sys

import cv2
import numpy as np
from skimage import data


def main():
    out = pathlib.Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    pics = {"gravel": data.gravel(), "moon": data.moon(), "grass": data.grass(), "brick": data.brick()}
    for name, img in pics.items():
        cv2.imwrite(str(out / f"{name}.png"), img)
    tiles = [cv2.resize(p, (512, 512)) for p in pics.values()]
    cv2.imwrite(str(out / "mixed.png"), np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:])]))


if __name__ == "__main__":
    main()
