"""Text encoders behind one protocol, chosen by a spec string such as `wordllama:l2_supercat_256`.

The spec is also what a scene's `encoder` field holds, so that a scene is only ever queried with the
text encoder that lives in the same feature space as its primitives.
"""

from __future__ import annotations

import contextlib
import functools
import logging
from collections.abc import Iterator, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from ashita.errors import BackendError

DEFAULT_ENCODER = "wordllama:l2_supercat_256"


@runtime_checkable
class TextEncoder(Protocol):
    """Maps texts to L2-normalised float32 vectors of one feature space."""

    spec: str
    dim: int

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        """(n, dim) float32, unit rows."""
        ...


def normalise_rows(array: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length as float32 (zero rows stay zero)."""
    # the norm in float64: a float32 row of 1e38s has an infinite float32 norm (and became zero)
    array = np.asarray(array, dtype=np.float64)
    norms = np.linalg.norm(array, axis=1, keepdims=True)
    return np.where(norms > 0, array / np.maximum(norms, 1e-300), 0.0).astype(np.float32)


class CachedEncoder:
    """Wraps an encoder with an in-memory cache of text -> vector (word banks are re-embedded often)."""

    def __init__(self, inner: TextEncoder):
        self.inner = inner
        self.spec = inner.spec
        self.dim = inner.dim
        self._cache: dict[str, np.ndarray] = {}

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        texts = [str(t) for t in texts]
        missing = sorted({t for t in texts if t not in self._cache})
        if missing:
            vectors = self.inner.encode(missing)
            for text, vec in zip(missing, vectors, strict=True):
                self._cache[text] = vec
        if not texts:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.stack([self._cache[t] for t in texts]).astype(np.float32)


class WordLlamaEncoder:
    """WordLlama static token embeddings (ships in its wheel; offline, fast, name-overlap semantics)."""

    def __init__(self, config: str = "l2_supercat", dim: int = 256):
        try:
            from pathlib import Path

            with root_logging_kept():
                import wordllama
                from wordllama import WordLlama
        except ImportError as exc:  # pragma: no cover - core dependency
            raise BackendError("wordllama is not installed: pip install wordllama") from exc
        try:
            self._model = WordLlama.load(
                config=config,
                dim=dim,
                cache_dir=Path(wordllama.__file__).parent,
                disable_download=True,
            )
        except Exception as exc:  # wordllama raises plain exceptions for missing weights
            raise BackendError(
                f"cannot load WordLlama {config}_{dim} from the installed wheel: {exc}"
            ) from None
        self.spec = f"wordllama:{config}_{dim}"
        self.dim = dim

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        if len(texts) == 0:
            return np.zeros((0, self.dim), dtype=np.float32)
        vectors = self._model.embed([readable_text(t) for t in texts], norm=True)
        return normalise_rows(np.asarray(vectors))


@contextlib.contextmanager
def root_logging_kept() -> Iterator[None]:
    """Undo what an import does to the root logger: wordllama runs `logging.basicConfig(level=INFO)`
    at import, which would print httpx and matplotlib INFO lines on stderr (even with --quiet)."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        yield
    finally:
        for handler in root.handlers[:]:
            if handler not in handlers:
                root.removeHandler(handler)
        root.setLevel(level)


def readable_text(text: str) -> str:
    # HM3D-style labels use underscores for spaces ("kitchen_cabinet").
    return str(text).replace("_", " ").strip() or "thing"


def parse_spec(spec: str) -> tuple[str, str]:
    kind, sep, name = spec.partition(":")
    if not sep or not kind or not name:
        raise BackendError(
            f"encoder spec '{spec}' must look like KIND:NAME, e.g. {DEFAULT_ENCODER}"
        )
    return kind, name


ENCODER_KINDS = ("wordllama", "minilm", "open_clip")


def check_spec(spec: str) -> None:
    """Raise a BackendError unless `spec` names a known encoder kind in its form (nothing is
    loaded): a scene recording a spec no command can build would be rejected by every command."""
    kind, name = parse_spec(spec)
    if kind not in ENCODER_KINDS:
        raise BackendError(
            f"unknown encoder kind '{kind}' in '{spec}' (known: {', '.join(ENCODER_KINDS)})"
        )
    if kind == "wordllama":
        config, _, dim = name.rpartition("_")
        if not config or not dim.isdigit():
            raise BackendError(
                f"wordllama spec '{spec}' must be wordllama:CONFIG_DIM, e.g. {DEFAULT_ENCODER}"
            )
    if any(c.isspace() or not c.isprintable() for c in spec):
        raise BackendError(f"encoder spec {spec!r} contains blanks or control characters")


@functools.lru_cache(maxsize=8)
def make_encoder(spec: str = DEFAULT_ENCODER) -> TextEncoder:
    """Build (once per process) the text encoder a spec names."""
    kind, name = parse_spec(spec)
    if kind == "wordllama":
        config, _, dim = name.rpartition("_")
        if not config or not dim.isdigit():
            raise BackendError(
                f"wordllama spec '{spec}' must be wordllama:CONFIG_DIM, e.g. {DEFAULT_ENCODER}"
            )
        return CachedEncoder(WordLlamaEncoder(config, int(dim)))
    if kind == "minilm":
        from ashita.backends.embedding.minilm import MiniLMEncoder

        return CachedEncoder(MiniLMEncoder(name))
    if kind == "open_clip":
        from ashita.backends.embedding.open_clip import OpenCLIPEncoder

        return CachedEncoder(OpenCLIPEncoder.from_spec(name))
    raise BackendError(
        f"unknown encoder kind '{kind}' in '{spec}' (known: wordllama, minilm, open_clip)"
    )


def check_encoder_match(scene_encoder: str, text_encoder: str, *, force: bool = False) -> None:
    """Refuse to query a scene with a text encoder of another feature space."""
    if scene_encoder != text_encoder and not force:
        raise BackendError(
            f"scene features were made by '{scene_encoder}' but the text encoder is '{text_encoder}'; "
            f"use --encoder {scene_encoder} (or --force-encoder to override)"
        )
