"""The word bank: household item names, their embeddings and nearest-name lookup.

The word generator of the task update (docs/method.md, section 5, step 2) proposes, for a primitive that no
current item explains, the bank names closest to its feature. The bank ships as `wordbank.txt`
beside this module; how much of a real vocabulary it names is measured in `ashita.eval.hm3d_vocab`.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ashita.backends.embedding import TextEncoder, normalise_rows
from ashita.data.io import atomic_save_npy
from ashita.errors import BackendError, FormatError
from ashita.text.vocab import match_key, normalise_name

WORDBANK_RESOURCE = "wordbank.txt"


def parse_wordbank(text: str, source: str = "word bank") -> tuple[str, ...]:
    """Names from word-bank text: one per line, `#` comments, first spelling of each name kept."""
    names: list[str] = []
    seen: set[str] = set()
    for line in text.splitlines():
        name = normalise_name(line.split("#", 1)[0])
        if not name:
            continue
        key = match_key(name)
        if key not in seen:
            seen.add(key)
            names.append(name)
    if not names:
        raise FormatError(f"{source}: holds no names")
    return tuple(names)


def load_wordbank(path: str | os.PathLike | None = None) -> tuple[str, ...]:
    """The names of a word-bank file (default: the shipped household list), deduplicated, in file order."""
    if path is None:
        text = resources.files(__package__).joinpath(WORDBANK_RESOURCE).read_text(encoding="utf-8")
        return parse_wordbank(text, f"ashita/hierarchy/{WORDBANK_RESOURCE}")
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not UTF-8 text") from None
    return parse_wordbank(text, str(path))


def names_digest(names: Sequence[str]) -> str:
    """Short SHA-256 of a name list, order included (keys the embedding cache)."""
    return hashlib.sha256("\n".join(names).encode("utf-8")).hexdigest()[:16]


def default_cache_dir() -> Path:
    """`$XDG_CACHE_HOME/ashita/wordbank`, falling back to `~/.cache/ashita/wordbank`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join("~", ".cache")
    return Path(base).expanduser() / "ashita" / "wordbank"


def cache_path(cache_dir: Path, encoder_spec: str, names: Sequence[str]) -> Path:
    """Where the embeddings of `names` by `encoder_spec` are stored on disk."""
    safe_spec = re.sub(r"[^A-Za-z0-9._-]+", "_", encoder_spec).strip("_")
    return cache_dir / f"{safe_spec}-{names_digest(names)}.npy"


# Rows labelled per `nearest` call in `nearest_labels`: the (rows, names) similarity block stays
# ~10 MB on a 100,000-primitive map instead of N x names.
_LABEL_CHUNK = 4096


@dataclass(frozen=True)
class WordBankConfig:
    """Where the names come from and whether their embeddings persist between runs."""

    names_path: Path | None = None
    """Word-bank file (one name per line, `#` comments); None uses the shipped household list."""
    disk_cache: bool = True
    """Keep embeddings under `cache_dir` so that a bank is embedded once per encoder and list."""
    cache_dir: Path | None = None
    """Embedding cache folder; None means `default_cache_dir()`."""


# (encoder spec, names digest) -> unit-row embeddings, shared by every WordBank of the process.
_MEMORY_CACHE: dict[tuple[str, str], np.ndarray] = {}


class WordBank:
    """Names and their unit embeddings in one encoder's feature space."""

    def __init__(self, names: Sequence[str], embeddings: np.ndarray, encoder_spec: str):
        embeddings = np.asarray(embeddings, dtype=np.float32)
        if embeddings.ndim != 2 or embeddings.shape[0] != len(names) or not names:
            raise ValueError(
                f"word bank needs one embedding row per name: {len(names)} names, "
                f"embeddings of shape {embeddings.shape}"
            )
        self.names: tuple[str, ...] = tuple(names)
        self.embeddings = normalise_rows(embeddings)
        self.embeddings.setflags(write=False)
        self.encoder_spec = encoder_spec
        self._label_cache: dict[tuple, tuple[str, ...]] = {}

    @classmethod
    def build(cls, encoder: TextEncoder, config: WordBankConfig | None = None) -> WordBank:
        """Embed a word bank with `encoder`, reusing the process and disk caches when they hold it."""
        config = config or WordBankConfig()
        names = load_wordbank(config.names_path)
        key = (encoder.spec, names_digest(names))
        embeddings = _MEMORY_CACHE.get(key)
        path = None
        if embeddings is None and config.disk_cache:
            path = cache_path(config.cache_dir or default_cache_dir(), encoder.spec, names)
            embeddings = _read_cached(path, (len(names), encoder.dim))
        if embeddings is None:
            embeddings = normalise_rows(encoder.encode(list(names)))
            if embeddings.shape != (len(names), encoder.dim):
                raise BackendError(
                    f"encoder '{encoder.spec}' returned shape {embeddings.shape} for "
                    f"{len(names)} names (expected ({len(names)}, {encoder.dim}))"
                )
            if path is not None:
                try:
                    atomic_save_npy(path, embeddings)
                except OSError:
                    pass  # a read-only cache folder only costs re-embedding next time
        _MEMORY_CACHE[key] = embeddings
        return cls(names, embeddings, encoder.spec)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def dim(self) -> int:
        return int(self.embeddings.shape[1])

    def similarities(self, features: np.ndarray) -> np.ndarray:
        """(n, len(bank)) cosine similarities of feature rows (n, dim) to every name."""
        features = np.asarray(features, dtype=np.float32)
        if features.ndim != 2 or features.shape[1] != self.dim:
            raise ValueError(
                f"features must have shape (n, {self.dim}) for encoder '{self.encoder_spec}', "
                f"got {features.shape}"
            )
        if not np.all(np.isfinite(features)):
            raise ValueError("features hold NaN or infinite values")
        return normalise_rows(features) @ self.embeddings.T

    def nearest_labels(self, features: np.ndarray) -> tuple[str, ...]:
        """The most similar name of each feature row, computed once per feature array and bank
        (the alternating rounds relabel the same scene)."""
        features = np.ascontiguousarray(features)
        key = (features.shape, str(features.dtype), hashlib.sha256(features.tobytes()).hexdigest())
        if key not in self._label_cache:
            labels: list[str] = []
            for start in range(0, features.shape[0], _LABEL_CHUNK):  # bounded similarity blocks
                labels += [
                    best[0][0] for best in self.nearest(features[start : start + _LABEL_CHUNK], 1)
                ]
            self._label_cache[key] = tuple(labels)
        return self._label_cache[key]

    def nearest(self, features: np.ndarray, k: int) -> list[list[tuple[str, float]]]:
        """The k most similar names per feature row, best first, with their cosine similarities.

        Ties are broken by bank order, so results are deterministic.
        """
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        sims = self.similarities(features)
        k = min(k, len(self.names))
        if k < len(self.names):
            top = np.argpartition(-sims, k - 1, axis=1)[:, :k]
        else:
            top = np.broadcast_to(np.arange(len(self.names)), sims.shape)
        top_sims = np.take_along_axis(sims, top, axis=1)
        order = np.lexsort((top, -top_sims), axis=-1)
        top = np.take_along_axis(top, order, axis=1)
        top_sims = np.take_along_axis(top_sims, order, axis=1)
        return [
            [(self.names[j], float(s)) for j, s in zip(row_idx, row_sims, strict=True)]
            for row_idx, row_sims in zip(top.tolist(), top_sims.tolist(), strict=True)
        ]


def _read_cached(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    # A stale or damaged cache file is re-embedded, never trusted.
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if array.shape != shape or array.dtype != np.float32 or not np.all(np.isfinite(array)):
        return None
    return array
