"""`ashita render SCENE_DIR --out RGBD_DIR`: a synthetic RGB-D sequence of a scene's boxes."""

from __future__ import annotations

import argparse
from pathlib import Path

from ashita.data import load_scene
from ashita.data.outputs import check_out_dir, output_set
from ashita.errors import AshitaError
from ashita.text.terminal import say

#: What a rendered RGB-D folder holds (an earlier render there is replaced whole).
RENDER_OUTPUTS = ("rgb", "depth", "instance", "labels.json", "intrinsics.json", "poses.txt")


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "render",
        help="render a scene's labelled boxes into an RGB-D sequence (input of `ashita frontend`)",
        description=(
            "Ray-casts the primitives of an ashita.scene/1 directory (labels required) from a camera "
            "path through the scene: a grid of stops with a full turn at each. Writes rgb/, depth/, "
            "instance/, labels.json, intrinsics.json and poses.txt, the layout `ashita frontend` reads. "
            "Needs the [frontend] extra."
        ),
    )
    parser.add_argument("scene_dir", type=Path, metavar="SCENE_DIR")
    parser.add_argument("--out", type=Path, required=True, metavar="RGBD_DIR")
    parser.add_argument(
        "--width", type=int, default=160, help="image width (default 160; 640 at most)"
    )
    parser.add_argument(
        "--height", type=int, default=120, help="image height (default 120; 480 at most)"
    )
    parser.add_argument("--spacing", type=float, default=2.5, help="metres between camera stops")
    parser.add_argument(
        "--spin-frames", type=int, default=16, help="frames per full turn at each stop"
    )
    parser.add_argument(
        "--up-spin-frames",
        type=int,
        default=0,
        metavar="N",
        help="frames of a second turn at each stop looking up 20 degrees (default 0: none)",
    )
    parser.add_argument(
        "--open-containers",
        action="store_true",
        help="survey with containers opened: a box enclosing most of another box (a cabinet "
        "holding plates, a shower holding shampoo) is drawn without its side facing the nearest "
        "stop, so its contents are seen (default: solid boxes, contents hidden)",
    )
    parser.add_argument(
        "--drift",
        type=float,
        default=0.0,
        metavar="M",
        help="pose drift per frame written to poses.txt (metres)",
    )
    return parser


def run(args: argparse.Namespace) -> int:
    from ashita.frontend.render import PoseNoise
    from ashita.frontend.synthetic import SurveyConfig, render_survey

    if not (8 <= args.width <= 640 and 8 <= args.height <= 480):
        raise AshitaError(f"image size {args.width}x{args.height} is outside 8x8 .. 640x480")
    survey = SurveyConfig(
        width=args.width,
        height=args.height,
        spacing=args.spacing,
        spin_frames=args.spin_frames,
        up_spin_frames=args.up_spin_frames,
        open_containers=args.open_containers,
    )
    check_out_dir(args.out, RENDER_OUTPUTS)
    prims = load_scene(args.scene_dir)
    if prims.labels is None:
        raise AshitaError(f"{args.scene_dir}: the scene has no labels to render instances from")
    noise = PoseNoise(drift_translation=args.drift) if args.drift > 0 else None
    with output_set(args.out, RENDER_OUTPUTS, {"command": "render"}) as staging:
        sequence = render_survey(prims, staging, survey=survey, pose_noise=noise)
    say(f"wrote {len(sequence.true_poses)} frames to {args.out}")
    return 0
