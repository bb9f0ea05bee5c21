"""Class-agnostic 2D segmentation behind one protocol: ground-truth masks, a weights-free graph
segmenter over colour and depth, and SAM from a local checkpoint.

Every backend returns an (H, W) int32 label image: 0 = no segment, 1..K = segments.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from ashita.errors import BackendError, FormatError
from ashita.frontend.sequence import RGBDFrame


@runtime_checkable
class Segmenter(Protocol):
    """Maps one RGB-D frame to a label image."""

    name: str

    def segment(self, frame: RGBDFrame) -> np.ndarray:
        """(H, W) int32 labels, 0 = none, 1..K = segments."""
        ...


@dataclass(frozen=True)
class SegmentFilterConfig:
    """Removal of tiny and depth-less segments, shared by all backends."""

    min_area_fraction: float = 0.002
    """Segments smaller than this share of the image are dropped."""
    min_valid_depth_fraction: float = 0.5
    """Segments with a smaller share of pixels with depth are dropped."""


def relabel(labels: np.ndarray) -> np.ndarray:
    """Renumber the non-zero labels to 1..K in increasing value (0 stays 0)."""
    flat = labels.ravel()
    if flat.size == 0:
        return labels.astype(np.int32)
    if flat.min() < 0 or flat.max() > 4 * flat.size + 65536:
        values, inverse = np.unique(labels, return_inverse=True)
        order = np.arange(values.size) + (0 if values[0] == 0 else 1)
        return order[inverse.reshape(labels.shape)].astype(np.int32)
    # A lookup table over the label values: linear time, no sort of the pixels.
    present = np.bincount(flat) > 0
    present[0] = False
    table = np.zeros(present.size, dtype=np.int32)
    table[present] = np.arange(1, int(present.sum()) + 1, dtype=np.int32)
    return table[labels]


def filter_segments(
    labels: np.ndarray, depth: np.ndarray, config: SegmentFilterConfig
) -> np.ndarray:
    """Drop tiny segments and segments without enough depth, then renumber 1..K."""
    flat = labels.ravel()
    n = int(flat.max()) + 1 if flat.size else 1
    area = np.bincount(flat, minlength=n)
    valid = np.bincount(flat, weights=(depth.ravel() > 0).astype(np.float64), minlength=n)
    keep = (area >= config.min_area_fraction * labels.size) & (
        valid >= config.min_valid_depth_fraction * np.maximum(area, 1)
    )
    keep[0] = False
    return relabel(np.where(keep[labels], labels, 0))


def majority_instance(segments: np.ndarray, instance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For segments 1..K: (K,) the ground-truth instance covering most of each and (K,) its share."""
    k = int(segments.max())
    if k == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    inside = segments > 0
    seg = segments[inside].astype(np.int64)
    inst = instance[inside].astype(np.int64)
    base = int(inst.max()) + 1
    codes = seg * base + inst
    if (k + 1) * base <= 4 * codes.size + 65536 and inst.min() >= 0:
        # Count the (segment, instance) pairs with one bincount: no sort of the pixels.
        histogram = np.bincount(codes, minlength=(k + 1) * base)
        pairs = np.flatnonzero(histogram)
        counts = histogram[pairs]
    else:
        pairs, counts = np.unique(codes, return_counts=True)
    pair_seg, pair_inst = pairs // base, pairs % base
    # For each segment keep its most frequent instance: sort by (segment, count).
    order = np.lexsort((counts, pair_seg))
    last = np.r_[pair_seg[order][1:] != pair_seg[order][:-1], True]
    best = order[last]
    totals = np.bincount(seg, minlength=k + 1)[1:]
    result = np.zeros(k, dtype=np.int64)
    share = np.zeros(k)
    result[pair_seg[best] - 1] = pair_inst[best]
    share[pair_seg[best] - 1] = counts[best] / totals[pair_seg[best] - 1]
    return result, share


class GroundTruthSegmenter:
    """Segments = the instance masks of the sequence (Habitat / HM3DSem style); id 0 is ignored."""

    name = "gt"

    def __init__(self, filters: SegmentFilterConfig | None = None):
        self.filters = filters or SegmentFilterConfig()

    def segment(self, frame: RGBDFrame) -> np.ndarray:
        if frame.instance is None:
            raise FormatError(
                f"frame {frame.stem}: the gt segmenter needs instance/ masks in the RGB-D directory"
            )
        return filter_segments(frame.instance, frame.depth, self.filters)


@dataclass(frozen=True)
class GraphSegmenterConfig:
    """Felzenszwalb graph segmentation on colour, cut along depth discontinuities."""

    scale: float = 250.0
    """Felzenszwalb scale at 640x480 (larger = bigger segments); scaled with the square root of
    the image area."""
    sigma: float = 4.0
    """Gaussian smoothing before segmentation (pixels at 640x480; scaled with image width):
    strong enough to flatten surface texture."""
    min_size: int = 1600
    """Felzenszwalb minimum component size at 640x480 (pixels; scaled with image area)."""
    depth_edge: float = 0.04
    """Neighbouring pixels whose depths differ by more than this share of the nearer depth are
    cut apart."""
    max_width: int = 320
    """Frames wider than this are colour-segmented at an integer fraction of their size (at most
    this wide) and the labels scaled back up; depth edges stay at full size (0: always full
    size). Felzenszwalb is most of the graph segmenter's time: 640x480 at 320x240 is about 4x
    faster."""
    filters: SegmentFilterConfig = SegmentFilterConfig()


class GraphSegmenter:
    """A weights-free segmenter: Felzenszwalb over colour (scikit-image), then connected components
    that never cross a depth edge, then removal of tiny and invalid segments."""

    name = "graph"

    def __init__(self, config: GraphSegmenterConfig | None = None):
        self.config = config or GraphSegmenterConfig()
        try:
            import skimage.measure
            import skimage.segmentation
        except ImportError as exc:
            raise BackendError(
                "the graph segmenter needs scikit-image: pip install 'ashita[frontend]' "
                "(or pip install scikit-image)"
            ) from exc
        self._felzenszwalb = skimage.segmentation.felzenszwalb
        self._components = skimage.measure.label

    def segment(self, frame: RGBDFrame) -> np.ndarray:
        cfg = self.config
        full_h, full_w = frame.depth.shape
        factor = -(-full_w // cfg.max_width) if cfg.max_width > 0 else 1
        color = frame.color
        if factor > 1:
            # Block means: each small pixel is the mean colour of a factor x factor block.
            hh, ww = full_h // factor, full_w // factor
            block = color[: hh * factor, : ww * factor].reshape(hh, factor, ww, factor, 3)
            color = block.mean(axis=(1, 3)).astype(np.uint8)
        h, w = color.shape[:2]
        area_ratio = (h * w) / (640 * 480)
        labels = self._felzenszwalb(
            color,
            scale=cfg.scale * np.sqrt(area_ratio),
            sigma=cfg.sigma * w / 640,
            min_size=max(4, int(cfg.min_size * area_ratio)),
            channel_axis=-1,
        )
        if factor > 1:
            labels = np.repeat(np.repeat(labels, factor, axis=0), factor, axis=1)
            # Rows / columns left over by the integer division take their neighbours' labels.
            labels = np.pad(
                labels, ((0, full_h - labels.shape[0]), (0, full_w - labels.shape[1])), mode="edge"
            )
        edges = depth_edges(frame.depth, cfg.depth_edge)
        labels = np.where(edges, -1, labels.astype(np.int64)) + 1
        # Connected components of equal label never cross an edge pixel (label 0 is background).
        components = self._components(labels, background=0, connectivity=1)
        return filter_segments(components.astype(np.int32), frame.depth, cfg.filters)


def depth_edges(depth: np.ndarray, relative: float) -> np.ndarray:
    """(H, W) bool: pixels without depth, or on either side of a depth discontinuity.

    A discontinuity is a step between neighbours that departs from the steps on both sides by
    more than `relative` times the depth: slanted planes (floors seen at grazing angles) change
    depth smoothly and are not cut, object boundaries are.
    """
    edges = depth <= 0
    d = depth.astype(np.float64)
    for axis in (0, 1):
        step = np.diff(d, axis=axis)
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 1)
        padded = np.pad(step, pad, mode="edge")
        before = np.take(padded, np.arange(0, step.shape[axis]), axis=axis)
        after = np.take(padded, np.arange(2, step.shape[axis] + 2), axis=axis)
        near = np.minimum(
            np.take(d, np.arange(step.shape[axis]), axis=axis),
            np.take(d, np.arange(1, step.shape[axis] + 1), axis=axis),
        )
        limit = relative * near
        jump = (
            (np.abs(step) > limit)
            & (np.abs(step - before) > limit)
            & (np.abs(step - after) > limit)
        )
        if axis == 0:
            edges[:-1, :] |= jump
            edges[1:, :] |= jump
        else:
            edges[:, :-1] |= jump
            edges[:, 1:] |= jump
    return edges


@dataclass(frozen=True)
class SAMConfig:
    """Segment Anything from a local checkpoint (automatic mask generation)."""

    checkpoint: str | None = None
    """Path of the checkpoint file (e.g. sam_vit_b_01ec64.pth, or an ultralytics sam2_b.pt)."""
    model_type: Literal["auto", "vit_b", "vit_l", "vit_h"] = "auto"
    """segment_anything architecture; auto reads it from the file name."""
    device: str = "cpu"
    points_per_side: int = 16
    """Prompt grid of the automatic mask generator."""
    pred_iou_thresh: float = 0.86
    stability_score_thresh: float = 0.92
    filters: SegmentFilterConfig = SegmentFilterConfig()


class SAMSegmenter:
    """Class-agnostic masks from SAM (`segment_anything`, else `ultralytics`) on a local checkpoint.

    Overlapping masks are flattened so that each pixel belongs to the smallest mask covering it.
    """

    name = "sam"

    def __init__(self, config: SAMConfig):
        if not config.checkpoint:
            raise BackendError("the sam segmenter needs a local checkpoint (--sam-checkpoint PATH)")
        path = Path(config.checkpoint)
        if not path.is_file():
            raise BackendError(f"{path}: SAM checkpoint not found")
        self.config = config
        self._generate = _load_segment_anything(path, config) or _load_ultralytics(path, config)

    def segment(self, frame: RGBDFrame) -> np.ndarray:
        masks = self._generate(frame.color)
        return filter_segments(
            flatten_masks(masks, frame.depth.shape), frame.depth, self.config.filters
        )


def flatten_masks(masks: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Overlapping boolean masks -> label image; the smallest covering mask wins each pixel."""
    labels = np.zeros(shape, dtype=np.int32)
    areas = [int(m.sum()) for m in masks]
    for rank, k in enumerate(np.argsort(areas)[::-1], start=1):
        labels[masks[k].astype(bool)] = rank
    return relabel(labels)


def _model_type(path: Path, config: SAMConfig) -> str:
    if config.model_type != "auto":
        return config.model_type
    for kind in ("vit_b", "vit_l", "vit_h"):
        if kind in path.name:
            return kind
    raise BackendError(f"{path}: cannot tell the SAM architecture from the name; pass model_type")


def _load_segment_anything(path: Path, config: SAMConfig):
    try:
        from segment_anything import SamAutomaticMaskGenerator, sam_model_registry
    except ImportError:
        return None
    model_type = _model_type(path, config)
    try:
        model = sam_model_registry[model_type](checkpoint=str(path))
    except Exception as exc:  # torch raises many kinds for a bad checkpoint
        raise BackendError(
            f"{path}: cannot load as a SAM {model_type} checkpoint ({exc})"
        ) from None
    model.to(config.device).eval()
    generator = SamAutomaticMaskGenerator(
        model,
        points_per_side=config.points_per_side,
        pred_iou_thresh=config.pred_iou_thresh,
        stability_score_thresh=config.stability_score_thresh,
    )

    def generate(color: np.ndarray) -> list[np.ndarray]:
        import torch

        with torch.inference_mode():
            return [m["segmentation"] for m in generator.generate(color)]

    return generate


def _load_ultralytics(path: Path, config: SAMConfig):
    try:
        from ultralytics import SAM
    except ImportError:
        raise BackendError(
            "the sam segmenter needs segment_anything or ultralytics: "
            "pip install segment-anything torch torchvision (or pip install ultralytics)"
        ) from None
    try:
        model = SAM(str(path))
    except Exception as exc:
        raise BackendError(f"{path}: ultralytics cannot load this SAM checkpoint ({exc})") from None

    def generate(color: np.ndarray) -> list[np.ndarray]:
        results = model(color[:, :, ::-1], device=config.device, verbose=False)
        if not results or results[0].masks is None:
            return []
        return list(results[0].masks.data.cpu().numpy().astype(bool))

    return generate


SegmenterName = Literal["gt", "graph", "sam"]


def make_segmenter(
    name: SegmenterName,
    *,
    graph: GraphSegmenterConfig | None = None,
    sam: SAMConfig | None = None,
    filters: SegmentFilterConfig | None = None,
) -> Segmenter:
    """The segmenter a name selects."""
    if name == "gt":
        return GroundTruthSegmenter(filters)
    if name == "graph":
        return GraphSegmenter(graph)
    if name == "sam":
        return SAMSegmenter(sam or SAMConfig())
    raise BackendError(f"unknown segmenter '{name}' (known: gt, graph, sam)")
