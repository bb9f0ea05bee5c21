"""Frames per second of the RGB-D frontend on rendered rooms (640x480 and 320x240).

Run: python benchmarks/frontend_fps.py [--frames N]
Times `run_frontend` (PNG decoding included, rendering excluded) for the gt and graph segmenters.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from ashita.frontend.pipeline import FrontendConfig, run_frontend
from ashita.frontend.render import (
    BoxWorld,
    default_intrinsics,
    look_around_trajectory,
    render_sequence,
)


def room(n_boxes: int = 20, seed: int = 0) -> BoxWorld:
    rng = np.random.default_rng(seed)
    angles = rng.uniform(0, 2 * np.pi, n_boxes)
    radius = rng.uniform(1.5, 3.5, n_boxes)
    extents = rng.uniform(0.3, 1.2, (n_boxes, 3))
    centers = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), extents[:, 2] / 2])
    return BoxWorld.from_boxes(centers, extents, [f"object {k % 7}" for k in range(n_boxes)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    args = parser.parse_args()
    poses = look_around_trajectory(np.array([[0.0, 0.0]]), spin_frames=args.frames)
    world = room()
    print(
        f"{'resolution':>10}  {'segmenter':>9}  {'frames/s':>8}  {'cpu s/frame':>11}  "
        "primitives  association"
    )
    for width, height in ((640, 480), (320, 240)):
        with tempfile.TemporaryDirectory() as tmp:
            render_sequence(world, poses, Path(tmp), intrinsics=default_intrinsics(width, height))
            for segmenter in ("gt", "graph"):
                cpu = time.process_time()
                result = run_frontend(tmp, FrontendConfig(segmenter=segmenter))
                cpu = (time.process_time() - cpu) / max(result.stats["frames"], 1)
                fps = result.stats["frames_per_second"]
                acc = result.association_accuracy()
                print(
                    f"{width}x{height:<4}  {segmenter:>9}  {fps:8.2f}  {cpu:11.3f}  "
                    f"{len(result.primitives):10d}  {acc:11.3f}"
                )


if __name__ == "__main__":
    main()
