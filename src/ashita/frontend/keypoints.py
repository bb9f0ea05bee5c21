"""Keypoint detection and matching for the visual term of the association score.

ORB (OpenCV) by default; DISK + LightGlue through kornia from local weights as an option.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from ashita.errors import BackendError


@dataclass(frozen=True, eq=False)
class Keypoints:
    """Keypoints of one image region: (K, 2) float32 pixel positions (x, y), (K, D) descriptors,
    and the (height, width) of the image they came from."""

    xy: np.ndarray
    descriptors: np.ndarray
    image_size: tuple[int, int]

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def select(self, rows: np.ndarray) -> Keypoints:
        return Keypoints(self.xy[rows], self.descriptors[rows], self.image_size)

    def inside(self, segments: np.ndarray, label: int) -> Keypoints:
        """The keypoints lying on segment `label` of a label image."""
        cols = np.clip(self.xy[:, 0].astype(np.int64), 0, segments.shape[1] - 1)
        rows = np.clip(self.xy[:, 1].astype(np.int64), 0, segments.shape[0] - 1)
        return self.select(np.flatnonzero(segments[rows, cols] == label))

    def by_label(self, segments: np.ndarray, k: int) -> list[Keypoints]:
        """The keypoints of each segment 1..k of a label image (one lookup for all segments)."""
        cols = np.clip(self.xy[:, 0].astype(np.int64), 0, segments.shape[1] - 1)
        rows = np.clip(self.xy[:, 1].astype(np.int64), 0, segments.shape[0] - 1)
        labels = segments[rows, cols]
        order = np.argsort(labels, kind="stable")
        bounds = np.searchsorted(labels[order], np.arange(1, k + 2))
        return [self.select(order[bounds[j] : bounds[j + 1]]) for j in range(k)]

    @staticmethod
    def concatenate(parts: list[Keypoints]) -> Keypoints:
        return Keypoints(
            np.concatenate([p.xy for p in parts]),
            np.concatenate([p.descriptors for p in parts]),
            parts[-1].image_size,
        )


@runtime_checkable
class KeypointMatcher(Protocol):
    name: str

    def detect(self, color: np.ndarray) -> Keypoints:
        """Keypoints of a whole (H, W, 3) uint8 RGB frame."""
        ...

    def match_scores(self, a: Keypoints, b: Keypoints) -> np.ndarray:
        """(M,) scores in (0, 1] of the accepted matches between two keypoint sets."""
        ...


@dataclass(frozen=True)
class ORBConfig:
    """OpenCV ORB detection and Hamming matching with Lowe's ratio test."""

    features_at_640: int = 1500
    """Keypoints per frame at 640x480; scaled with image area."""
    patch_size_at_640: int = 31
    """ORB patch size at 640x480; scaled with image width (at least 9)."""
    fast_threshold: int = 12
    ratio: float = 0.8
    """Lowe ratio: best distance must be below ratio x second best."""
    max_distance: int = 64
    """Matches with a larger Hamming distance (of 256 bits) are rejected."""


class ORBMatcher:
    name = "orb"

    def __init__(self, config: ORBConfig | None = None):
        try:
            import cv2
        except ImportError as exc:
            raise BackendError(
                "ORB keypoints need OpenCV: pip install opencv-python-headless"
            ) from exc
        self._cv2 = cv2
        self.config = config or ORBConfig()
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._orb: dict[tuple[int, int], object] = {}

    def _detector(self, height: int, width: int):
        if (height, width) not in self._orb:
            cfg = self.config
            patch = max(9, int(round(cfg.patch_size_at_640 * width / 640)))
            count = max(50, int(cfg.features_at_640 * height * width / (640 * 480)))
            self._orb[(height, width)] = self._cv2.ORB_create(  # type: ignore[attr-defined]
                nfeatures=count,
                scaleFactor=1.2,
                nlevels=8 if width >= 320 else 4,
                edgeThreshold=patch,
                patchSize=patch,
                fastThreshold=cfg.fast_threshold,
            )
        return self._orb[(height, width)]

    def detect(self, color: np.ndarray) -> Keypoints:
        gray = self._cv2.cvtColor(color, self._cv2.COLOR_RGB2GRAY)
        keypoints, descriptors = self._detector(*gray.shape).detectAndCompute(gray, None)
        if descriptors is None or not keypoints:
            return Keypoints(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8), gray.shape)
        xy = np.array([kp.pt for kp in keypoints], dtype=np.float32)
        return Keypoints(xy, descriptors, gray.shape)

    def match_scores(self, a: Keypoints, b: Keypoints) -> np.ndarray:
        if len(a) == 0 or len(b) < 2:
            return np.zeros(0)
        pairs = self._matcher.knnMatch(a.descriptors, b.descriptors, k=2)
        cfg = self.config
        scores = [
            1.0 - best.distance / 256.0
            for pair in pairs
            if len(pair) == 2
            for best, second in [pair]
            if best.distance < cfg.ratio * second.distance and best.distance <= cfg.max_distance
        ]
        return np.asarray(scores, dtype=np.float64)


@dataclass(frozen=True)
class LightGlueConfig:
    """DISK keypoints and LightGlue matching (kornia) from local weight files."""

    disk_weights: str | None = None
    """Path of DISK weights (kornia's depth-save.pth: a dict with an 'extractor' entry, or a
    plain state dict)."""
    lightglue_weights: str | None = None
    """Path of LightGlue-for-DISK weights (disk_lightglue.pth)."""
    max_keypoints: int = 1024
    device: str = "cpu"
    min_confidence: float = 0.2
    """Matches below this LightGlue confidence are rejected."""


class LightGlueMatcher:
    name = "lightglue"

    def __init__(self, config: LightGlueConfig):
        try:
            import kornia.feature as KF
            import torch
        except ImportError as exc:
            raise BackendError(
                "LightGlue keypoints need kornia and torch: pip install kornia torch"
            ) from exc
        for what, path in (("DISK", config.disk_weights), ("LightGlue", config.lightglue_weights)):
            if not path or not Path(path).is_file():
                raise BackendError(f"{path or '<unset>'}: local {what} weights not found")
        self.config = config
        self._torch = torch
        self._disk = KF.DISK()
        state = torch.load(str(config.disk_weights), map_location="cpu")
        self._disk.load_state_dict(
            state.get("extractor", state) if isinstance(state, dict) else state
        )
        self._disk.to(config.device).eval()
        self._glue = KF.LightGlue("disk", weights=None)
        self._glue.load_state_dict(
            torch.load(str(config.lightglue_weights), map_location="cpu"), strict=False
        )
        self._glue.to(config.device).eval()

    def detect(self, color: np.ndarray) -> Keypoints:
        torch = self._torch
        h, w = color.shape[:2]
        # DISK needs sides divisible by 16.
        ph, pw = (16 - h % 16) % 16, (16 - w % 16) % 16
        image = np.pad(color, ((0, ph), (0, pw), (0, 0)))
        tensor = (
            torch.from_numpy(image).permute(2, 0, 1)[None].float().div(255).to(self.config.device)
        )
        with torch.inference_mode():
            features = self._disk(tensor, n=self.config.max_keypoints, pad_if_not_divisible=False)[
                0
            ]
        xy = features.keypoints.cpu().numpy().astype(np.float32)
        inside = (xy[:, 0] < w) & (xy[:, 1] < h)
        return Keypoints(xy[inside], features.descriptors.cpu().numpy()[inside], (h, w))

    def match_scores(self, a: Keypoints, b: Keypoints) -> np.ndarray:
        if len(a) == 0 or len(b) == 0:
            return np.zeros(0)
        torch = self._torch
        dev = self.config.device

        def side(k: Keypoints) -> dict:
            return {
                "keypoints": torch.from_numpy(k.xy)[None].to(dev),
                "descriptors": torch.from_numpy(k.descriptors)[None].float().to(dev),
                "image_size": torch.tensor([[k.image_size[1], k.image_size[0]]], device=dev),
            }

        with torch.inference_mode():
            out = self._glue({"image0": side(a), "image1": side(b)})
        scores = out["scores"][0].cpu().numpy() if "scores" in out else np.zeros(0)
        return scores[scores >= self.config.min_confidence].astype(np.float64)


KeypointName = Literal["orb", "lightglue", "none"]


def make_matcher(
    name: KeypointName, *, orb: ORBConfig | None = None, lightglue: LightGlueConfig | None = None
) -> KeypointMatcher | None:
    """The keypoint backend a name selects (None for "none": text similarity only)."""
    if name == "none":
        return None
    if name == "orb":
        return ORBMatcher(orb)
    if name == "lightglue":
        return LightGlueMatcher(lightglue or LightGlueConfig())
    raise BackendError(f"unknown keypoints '{name}' (known: orb, lightglue, none)")
