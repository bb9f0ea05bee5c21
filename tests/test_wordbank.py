"""Word bank: loading, nearest-name lookup, embedding caches and vocabulary coverage."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from ashita.backends.embedding import DEFAULT_ENCODER, make_encoder, normalise_rows
from ashita.errors import FormatError
from ashita.eval.hm3d_vocab import (
    HM3D_SYNONYMS,
    JUNK_LABELS,
    STRUCTURAL_LABELS,
    coverage,
    load_label_counts,
)
from ashita.hierarchy import wordbank as wb
from ashita.hierarchy.wordbank import (
    WordBank,
    WordBankConfig,
    cache_path,
    load_wordbank,
    match_key,
    parse_wordbank,
)

_REPO = Path(__file__).resolve().parents[1]


def _hm3d_labels() -> Path | None:
    candidates = [os.environ.get("ASHITA_HM3D_LABELS", "")]
    candidates += [
        str(base / "shared" / "data" / "hm3d_object_labels.tsv") for base in (_REPO, _REPO.parent)
    ]
    for candidate in candidates:
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    return None


class FakeEncoder:
    """Fixed vectors per text; counts calls so that cache hits can be seen."""

    def __init__(self, vectors: dict[str, list[float]], spec: str = "fake:test"):
        self.vectors = vectors
        self.spec = spec
        self.dim = len(next(iter(vectors.values())))
        self.calls = 0

    def encode(self, texts):
        self.calls += 1
        return normalise_rows(np.array([self.vectors[t] for t in texts], dtype=np.float32))


# --- the shipped list ---


def test_shipped_bank_is_large_normalised_and_has_no_duplicates():
    names = load_wordbank()
    assert len(names) >= 500
    assert all(name == wb.normalise_name(name) and "_" not in name for name in names)
    raw = resources.files("ashita.hierarchy").joinpath("wordbank.txt").read_text(encoding="utf-8")
    entries = [line.split("#", 1)[0].strip() for line in raw.splitlines()]
    entries = [entry for entry in entries if entry]
    keys = [match_key(entry) for entry in entries]
    duplicates = sorted({key for key in keys if keys.count(key) > 1})
    assert duplicates == [], "the file repeats names (plural-insensitive)"
    assert len(entries) == len(names)
    for everyday in ("kitchen cabinet", "toothbrush", "dish soap", "television", "sofa", "towel"):
        assert everyday in names


def test_parse_wordbank_strips_comments_normalises_and_dedups():
    text = "# heading\nDish_Soap  \n\n  fork   # a utensil\nforks\nKnife\n"
    assert parse_wordbank(text) == ("dish soap", "fork", "knife")
    with pytest.raises(FormatError, match="no names"):
        parse_wordbank("# only a comment\n\n", "x.txt")


def test_load_wordbank_from_file_and_missing_file(tmp_path):
    path = tmp_path / "bank.txt"
    path.write_text("cup\nbowl\ncups\n", encoding="utf-8")
    assert load_wordbank(path) == ("cup", "bowl")
    with pytest.raises(FormatError, match="not found"):
        load_wordbank(tmp_path / "absent.txt")


@pytest.mark.parametrize(
    ("label", "key"),
    [
        ("Stack_of_Papers", "stack of paper"),
        ("boxes", "box"),
        ("shelves", "shelf"),
        ("knives", "knife"),
        ("toiletries", "toiletry"),
        ("glasses", "glasses"),
        ("clothes", "clothes"),
        ("glass", "glass"),
        ("bus", "bus"),
        ("cabinet__otherroom", "cabinet otherroom"),
    ],
)
def test_match_key(label, key):
    assert match_key(label) == key


def test_synonym_and_label_sets_are_consistent():
    bank_keys = {match_key(name) for name in load_wordbank()}
    for label, target in HM3D_SYNONYMS.items():
        assert label == wb.normalise_name(label)
        assert match_key(target) in bank_keys, f"synonym target '{target}' is not in the bank"
        assert match_key(label) not in bank_keys, f"'{label}' is already a bank name"
    for label in JUNK_LABELS | STRUCTURAL_LABELS:
        assert label == wb.normalise_name(label)
    assert not JUNK_LABELS & STRUCTURAL_LABELS


# --- nearest names ---


def test_nearest_orders_by_similarity_and_breaks_ties_by_bank_order():
    s = 1 / np.sqrt(2)
    encoder = FakeEncoder({"a": [1, 0, 0], "b": [0, 1, 0], "c": [s, s, 0]})
    bank = WordBank(("a", "b", "c"), encoder.encode(["a", "b", "c"]), encoder.spec)
    result = bank.nearest(np.array([[2.0, 0, 0], [0, 0, 0], [0, 0, 5.0]]), k=3)
    assert [name for name, _ in result[0]] == ["a", "c", "b"]
    assert [sim for _, sim in result[0]] == pytest.approx([1.0, s, 0.0], abs=1e-6)
    assert [name for name, _ in result[1]] == ["a", "b", "c"]  # all tied at 0
    assert [name for name, _ in result[2]] == ["a", "b", "c"]
    assert bank.nearest(np.array([[0.0, 1.0, 0.0]]), k=10)[0][0] == ("b", pytest.approx(1.0))
    assert len(bank.nearest(np.array([[0.0, 1.0, 0.0]]), k=2)[0]) == 2


def test_nearest_rejects_bad_features():
    encoder = FakeEncoder({"a": [1, 0], "b": [0, 1]})
    bank = WordBank(("a", "b"), encoder.encode(["a", "b"]), encoder.spec)
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        bank.nearest(np.zeros((1, 3)), k=1)
    with pytest.raises(ValueError, match="NaN"):
        bank.nearest(np.array([[np.nan, 0.0]]), k=1)
    with pytest.raises(ValueError, match="k must"):
        bank.nearest(np.zeros((1, 2)), k=0)


def test_default_encoder_finds_each_name_from_its_own_embedding(tmp_path):
    encoder = make_encoder(DEFAULT_ENCODER)
    bank = WordBank.build(encoder, WordBankConfig(cache_dir=tmp_path))
    assert len(bank) == len(load_wordbank()) and bank.dim == encoder.dim
    result = bank.nearest(bank.embeddings, k=2)
    mismatched = [name for name, row in zip(bank.names, result, strict=True) if row[0][0] != name]
    assert mismatched == []
    assert all(row[0][1] == pytest.approx(1.0, abs=1e-5) and row[1][1] < 0.9999 for row in result)
    feature = encoder.encode(["fork"])
    assert bank.nearest(feature, k=1)[0][0][0] == "fork"


# --- caches ---


def test_embeddings_are_cached_in_memory_and_on_disk(tmp_path, monkeypatch):
    monkeypatch.setattr(wb, "_MEMORY_CACHE", {})
    names_path = tmp_path / "bank.txt"
    names_path.write_text("cup\nplate\n", encoding="utf-8")
    config = WordBankConfig(names_path=names_path, cache_dir=tmp_path / "cache")
    encoder = FakeEncoder({"cup": [1, 0], "plate": [1, 1]}, spec="fake:odd/spec v1")

    first = WordBank.build(encoder, config)
    stored = cache_path(tmp_path / "cache", encoder.spec, ("cup", "plate"))
    assert stored.is_file() and stored.name.startswith("fake_odd_spec_v1-")
    np.testing.assert_allclose(np.load(stored), first.embeddings)
    WordBank.build(encoder, config)
    assert encoder.calls == 1  # memory cache

    monkeypatch.setattr(wb, "_MEMORY_CACHE", {})
    again = WordBank.build(encoder, config)
    assert encoder.calls == 1  # disk cache
    np.testing.assert_array_equal(again.embeddings, first.embeddings)

    monkeypatch.setattr(wb, "_MEMORY_CACHE", {})
    stored.write_bytes(b"not an npy file")
    WordBank.build(encoder, config)
    assert encoder.calls == 2  # a damaged cache file is re-embedded and rewritten
    np.testing.assert_allclose(np.load(stored), first.embeddings)
    assert [p.name for p in stored.parent.iterdir()] == [stored.name]  # no temp files left


def test_disk_cache_can_be_turned_off(tmp_path, monkeypatch):
    monkeypatch.setattr(wb, "_MEMORY_CACHE", {})
    names_path = tmp_path / "bank.txt"
    names_path.write_text("cup\n", encoding="utf-8")
    config = WordBankConfig(names_path=names_path, disk_cache=False, cache_dir=tmp_path / "cache")
    WordBank.build(FakeEncoder({"cup": [1.0, 0.0]}), config)
    assert not (tmp_path / "cache").exists()


# --- coverage ---


def test_coverage_on_a_hand_made_table():
    bank = ("sofa", "lamp", "kitchen cabinet")
    labels = [
        ("couch", 30),  # covered through the synonym
        ("lamp", 5),  # covered, merged with "lamps"
        ("lamps", 15),
        ("kitchen_cabinet", 10),  # covered, underscores normalised
        ("clutter", 25),
        ("banana", 15),  # synonym target not in the bank: uncovered
    ]
    synonyms = {"couch": "sofa", "banana": "fruit"}
    result = coverage(labels, synonyms, bank=bank)
    assert result.instance_share == pytest.approx(60 / 100)
    assert result.label_share == pytest.approx(3 / 5)
    assert result.missing_top == (("clutter", 25), ("banana", 15))

    without_clutter = coverage(labels, synonyms, bank=bank, exclude={"clutter"}, top=1)
    assert without_clutter.instance_share == pytest.approx(60 / 75)
    assert without_clutter.label_share == pytest.approx(3 / 4)
    assert without_clutter.missing_top == (("banana", 15),)

    instance_share, label_share, missing = coverage(dict(labels), {}, bank=bank)
    assert instance_share == pytest.approx(30 / 100)  # "couch" needs its synonym
    assert label_share == pytest.approx(2 / 5)
    assert missing[0] == ("couch", 30)


def test_coverage_rejects_empty_or_negative_tables():
    with pytest.raises(ValueError, match="positive count"):
        coverage({}, {}, bank=("cup",))
    with pytest.raises(ValueError, match="negative"):
        coverage({"cup": -1}, {}, bank=("cup",))


def test_load_label_counts(tmp_path):
    path = tmp_path / "labels.tsv"
    path.write_text(
        "label\tinstances\tscenes\ncup\t3\t1\nplate\t2\t2\ncup\t1\t1\n", encoding="utf-8"
    )
    assert load_label_counts(path) == {"cup": 4, "plate": 2}
    path.write_text("name\tcount\ncup\t3\n", encoding="utf-8")
    with pytest.raises(FormatError, match="header"):
        load_label_counts(path)
    path.write_text("label\tinstances\ncup\tmany\n", encoding="utf-8")
    with pytest.raises(FormatError, match="line 2"):
        load_label_counts(path)


def test_real_hm3d_coverage_is_at_least_90_percent_of_instances():
    path = _hm3d_labels()
    if path is None:
        pytest.skip("hm3d_object_labels.tsv not found (set ASHITA_HM3D_LABELS to its path)")
    counts = load_label_counts(path)
    assert sum(counts.values()) == 72093 and len(counts) == 1429
    assert coverage(counts).instance_share >= 0.90
    assert coverage(counts, exclude=JUNK_LABELS | STRUCTURAL_LABELS).instance_share >= 0.90
