"""`ashita import FORMAT SOURCE --out SCENE_DIR`: another system's map as an `ashita.scene/1` scene."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ashita.adapters import ImportConfig, SourceFormat, UpAxis, read_map, to_primitives
from ashita.data.io import atomic_write_json
from ashita.data.outputs import check_out_dir, output_set
from ashita.data.primitives import FEATURES_FILE, SCENE_FILE, save_scene
from ashita.errors import AshitaError
from ashita.text.terminal import say

IMPORT_RECORD = "import.json"
#: What an imported scene folder holds (an earlier import there is replaced whole).
SCENE_OUTPUTS = (SCENE_FILE, FEATURES_FILE, IMPORT_RECORD)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "import",
        help="turn a Hydra/Clio DSG, ConceptGraphs map or HOV-SG graph into an ashita scene",
        description=(
            "Read the objects of another system's 3D map (positions, boxes, open-vocabulary "
            "features) and write them as the primitives of an ashita.scene/1 directory. The "
            "scene records the encoder that made the features, so that it is only ever queried "
            "with the matching text encoder."
        ),
    )
    parser.add_argument(
        "format",
        choices=[f.value for f in SourceFormat],
        metavar="FORMAT",
        help="spark-dsg (Hydra, Clio, ashita's own export), conceptgraphs, or hovsg",
    )
    parser.add_argument(
        "source",
        metavar="SOURCE",
        help="DSG file (.json/.sparkdsg/.bson), ConceptGraphs .pkl.gz, or HOV-SG graph folder",
    )
    parser.add_argument(
        "--out", required=True, metavar="SCENE_DIR", help="scene directory to write"
    )
    parser.add_argument(
        "--encoder",
        metavar="SPEC",
        help="model that made the features, e.g. open_clip:ViT-H-14/laion2b_s32b_b79k "
        "(required when the source does not record it; overrides the record)",
    )
    parser.add_argument(
        "--layer",
        metavar="NAME_OR_KEY",
        help="spark-dsg: layer to import (SEGMENTS, OBJECTS, 2, 3[1]); default: segments, then objects",
    )
    parser.add_argument(
        "--up-axis",
        choices=[a.value for a in UpAxis],
        default=UpAxis.Z.value,
        help="the source's up axis; y-up maps (HOV-SG on HM3D/Habitat) are rotated to z-up",
    )
    parser.add_argument(
        "--embed-labels",
        action="store_true",
        help="use text embeddings of the object labels (made by --encoder, default wordllama) "
        "as features, e.g. for closed-set Hydra objects",
    )
    parser.add_argument(
        "--include-background",
        action="store_true",
        help="conceptgraphs: also import the wall/floor/ceiling background objects",
    )
    parser.add_argument(
        "--source-config",
        metavar="FILE",
        help="hovsg: the create_graph config (YAML/JSON) that names the CLIP model",
    )
    parser.add_argument("--name", help="scene name (default: from SOURCE)")
    return parser


# Options that only one source format reads; giving them for another is a mistake worth naming.
_FORMAT_OPTIONS = {
    "layer": ("--layer", SourceFormat.SPARK_DSG),
    "include_background": ("--include-background", SourceFormat.CONCEPTGRAPHS),
    "source_config": ("--source-config", SourceFormat.HOVSG),
}


def config_from_args(args: argparse.Namespace) -> ImportConfig:
    source_format = SourceFormat(args.format)
    for attribute, (flag, only) in _FORMAT_OPTIONS.items():
        if getattr(args, attribute) and source_format is not only:
            raise AshitaError(
                f"{flag} applies to '{only.value}' maps only, not '{source_format.value}'"
            )
    return ImportConfig(
        source_format=source_format,
        source=str(args.source),
        encoder=args.encoder,
        layer=args.layer,
        up_axis=UpAxis(args.up_axis),
        embed_labels=bool(args.embed_labels),
        include_background=bool(args.include_background),
        source_config=args.source_config,
        name=args.name,
    )


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    check_out_dir(Path(args.out), SCENE_OUTPUTS)
    imported = read_map(config)
    if config.encoder and imported.encoder and config.encoder != imported.encoder:
        say(
            f"ashita: note: the source records encoder '{imported.encoder}'; using --encoder "
            f"'{config.encoder}'",
            file=sys.stderr,
        )
    primitives = to_primitives(imported, config)
    out = Path(args.out)
    record = {
        "format": "ashita.import/1",
        "source": imported.source,
        "config": {
            key: (value.value if isinstance(value, (SourceFormat, UpAxis)) else value)
            for key, value in dataclasses.asdict(config).items()
        },
        "primitives": len(primitives),
        "feature_dim": primitives.dim,
        "encoder": primitives.encoder,
        "labelled": 0
        if primitives.labels is None
        else sum(lab is not None for lab in primitives.labels),
    }
    with output_set(out, SCENE_OUTPUTS, {"command": "import"}) as staging:
        save_scene(primitives, staging)
        atomic_write_json(staging / IMPORT_RECORD, record)
    say(
        f"imported {len(primitives)} primitives ({primitives.dim}-d features, encoder "
        f"{primitives.encoder}) from {imported.source} into {out}"
    )
    return 0
