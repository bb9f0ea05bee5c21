"""Honest generalisation: no benchmark task or step text is in the offline reasoner's knowledge file.

The offline reasoner answers by retrieval over `knowledge/household.json`; if the benchmark's texts
were copied into it, the benchmark would measure lookup, not generalisation. A benchmark text (task
or step, full suite) *leaks* when a knowledge text is

- the same text once case, punctuation and blanks are ignored, or
- a near-paraphrase: WordLlama cosine >= 0.95 AND Dice overlap of content-word stems >= 0.8,

and a benchmark *task* text quotes the knowledge when it holds a knowledge text of three or more
words verbatim (an alias "press a shirt" in the task "press a shirt for tomorrow": retrieval would
match it word for word, whatever the rest of the task says).

Why these thresholds: cosine alone cannot separate "switch on the lamp" from "switch off the lamp"
(both near 1), and word overlap alone flags different steps that share a noun ("turn on the desk
lamp" / "turn on the reading lamp"). With the short texts here (2 to 5 content words), Dice >= 0.8
allows at most one content word added or dropped, never one replaced (that is 0.75 or less for
texts of up to four content words); cosine >= 0.95 then requires the rest of the wording to say the
same thing. Stop words ("the", "a", "your") are ignored, so "dry your hands on the towel" and "dry
your hands on a towel" are the same text.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from ashita.backends.embedding import make_encoder, normalise_rows
from ashita.backends.llm.knowledge import (
    KNOWLEDGE_FILES,
    default_knowledge_paths,
    load_knowledge,
)
from suite_texts import benchmark_texts, full_suites

COSINE = 0.95
DICE = 0.8

_STOP = frozenset(
    "a an the and or of for to in on at by with from into onto off out up down over under your my "
    "our their his her its this that these those some any all it them you".split()
)


def _normal(text: str) -> str:
    return " ".join(re.findall(r"[a-z0-9]+", text.lower()))


def _stem(word: str) -> str:
    for suffix in ("ing", "es", "s"):
        if word.endswith(suffix) and len(word) - len(suffix) >= 3:
            return word[: -len(suffix)]
    return word


def _content(text: str) -> frozenset[str]:
    words = _normal(text).split()
    kept = [w for w in words if w not in _STOP] or words
    return frozenset(_stem(w) for w in kept)


def _dice(a: frozenset[str], b: frozenset[str]) -> float:
    return 2 * len(a & b) / (len(a) + len(b)) if a or b else 1.0


def test_content_words_and_dice_by_hand():
    assert _content("Dry your hands on the towel.") == _content("dry your hands on a towel")
    assert _dice(_content("sit in the armchair"), _content("sit down in the armchair")) == 1.0
    one_replaced = _dice(_content("turn on the desk lamp"), _content("turn on the reading lamp"))
    assert one_replaced == 2 * 2 / 6 < DICE
    assert _normal("  Boil the water!  ") == "boil the water"


@pytest.mark.parametrize("file", KNOWLEDGE_FILES)
def test_no_benchmark_text_is_in_the_knowledge_file(file):
    bench = benchmark_texts()
    path = next(p for p in default_knowledge_paths() if p.name == file)
    known = sorted(set(load_knowledge(path).all_texts()))
    assert len(bench) > 100 and len(known) > 100
    encoder = make_encoder()
    cos = normalise_rows(encoder.encode(bench)) @ normalise_rows(encoder.encode(known)).T
    known_normal = {_normal(k): k for k in known}
    known_content = [_content(k) for k in known]
    leaks, closest = [], []
    for i, text in enumerate(bench):
        if _normal(text) in known_normal:
            leaks.append((1.0, 1.0, text, known_normal[_normal(text)]))
            continue
        content = _content(text)
        dice = np.array([_dice(content, k) for k in known_content])
        flagged = np.flatnonzero((cos[i] >= COSINE) & (dice >= DICE))
        leaks += [(float(cos[i, j]), float(dice[j]), text, known[j]) for j in flagged]
        j = int(np.argmax(cos[i]))
        closest.append((float(cos[i, j]), float(dice[j]), text, known[j]))
    closest.sort(reverse=True)
    report = "\n".join(f"  cos {c:.3f} dice {d:.2f}: {a!r} ~ {b!r}" for c, d, a, b in closest[:8])
    leaked = "\n".join(f"  cos {c:.3f} dice {d:.2f}: {a!r} ~ {b!r}" for c, d, a, b in leaks)
    assert not leaks, (
        f"{len(leaks)} benchmark text(s) are in the offline knowledge file "
        f"(src/ashita/backends/llm/knowledge/{file}) or the benchmark activities "
        f"(src/ashita/eval/data/activities.json) copy it; reword one side:\n{leaked}\n"
        f"closest benchmark/knowledge pairs:\n{report}"
    )


def _quoted(known: str, text: str) -> bool:
    words = _normal(known).split()
    return len(words) >= 3 and f" {' '.join(words)} " in f" {_normal(text)} "


def test_quoting_by_hand():
    assert _quoted("press a shirt", "Press a shirt for tomorrow.")
    assert not _quoted("press a shirt", "press the shirts for tomorrow")
    assert not _quoted("iron", "iron a shirt")  # under three words: a name, not a phrasing


@pytest.mark.parametrize("file", KNOWLEDGE_FILES)
def test_no_benchmark_task_quotes_the_knowledge_file(file):
    tasks = sorted({t.text for c in full_suites() for t in c.tasks})
    path = next(p for p in default_knowledge_paths() if p.name == file)
    known = sorted(set(load_knowledge(path).all_texts()))
    assert len(tasks) > 40 and len(known) > 100
    quoted = [(k, t) for k in known for t in tasks if _quoted(k, t)]
    assert not quoted, f"{len(quoted)} benchmark task(s) quote {file}: " + "; ".join(
        f"{t!r} holds {k!r}" for k, t in quoted
    )
