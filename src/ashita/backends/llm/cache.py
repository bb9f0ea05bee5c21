"""Disk cache of validated LLM answers (SQLite) and the replay backend that serves only from it.

Key: sha256 of (llm spec, system prompt, user prompt, canonical schema JSON). Each row also keeps a
content key without the spec, so that `replay` can serve a cache written by any one model. The file is
safe to share between processes: WAL journal, a busy timeout, and each write its own transaction.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ashita.backends.llm.base import LLM, Query
from ashita.errors import BackendError

CACHE_FORMAT = "ashita.llm_cache/1"


def canonical_json(value: object) -> str:
    """JSON with sorted keys and no whitespace: equal values give equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def content_key(query: Query) -> str:
    """sha256 hex of (system, prompt, canonical schema): the question, whoever answers it."""
    return _sha256(["", query.system, query.prompt, canonical_json(query.schema)])


def cache_key(spec: str, query: Query) -> str:
    """sha256 hex of (llm spec, system, prompt, canonical schema)."""
    return _sha256([spec, query.system, query.prompt, canonical_json(query.schema)])


def _sha256(parts: list[str]) -> str:
    return hashlib.sha256(canonical_json(parts).encode("utf-8")).hexdigest()


class AnswerCache:
    """SQLite file of answers; opens a short-lived connection per operation (fork- and thread-safe)."""

    def __init__(self, path: str | os.PathLike, *, busy_timeout_s: float = 30.0):
        self.path = Path(path)
        self.busy_timeout_s = busy_timeout_s
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self._connect() as db:
                db.execute("PRAGMA journal_mode=WAL")
                with _transaction(db):
                    db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
                    db.execute(
                        "CREATE TABLE IF NOT EXISTS answers (key TEXT PRIMARY KEY, content_key TEXT "
                        "NOT NULL, spec TEXT NOT NULL, question TEXT NOT NULL, answer TEXT NOT NULL, "
                        "created REAL NOT NULL)"
                    )
                    db.execute(
                        "CREATE INDEX IF NOT EXISTS answers_content ON answers (content_key)"
                    )
                    db.execute(
                        "INSERT OR IGNORE INTO meta (key, value) VALUES ('format', ?)",
                        (CACHE_FORMAT,),
                    )
                row = db.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
        except (sqlite3.DatabaseError, OSError) as exc:
            raise BackendError(f"{self.path}: not a usable LLM cache ({exc})") from None
        if row is None or row[0] != CACHE_FORMAT:
            raise BackendError(
                f"{self.path}: LLM cache format {row and row[0]!r}, expected {CACHE_FORMAT}"
            )

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        db = sqlite3.connect(self.path, timeout=self.busy_timeout_s, isolation_level=None)
        try:
            db.execute(f"PRAGMA busy_timeout = {int(self.busy_timeout_s * 1000)}")
            yield db
        finally:
            db.close()

    def get(self, spec: str, query: Query) -> str | None:
        """The stored answer of `spec` to `query`, or None."""
        with self._guard(), self._connect() as db:
            row = db.execute(
                "SELECT answer FROM answers WHERE key = ?", (cache_key(spec, query),)
            ).fetchone()
        return None if row is None else row[0]

    def get_any(self, query: Query) -> list[tuple[str, str]]:
        """Every stored (spec, answer) for this question, whichever model answered, oldest first."""
        with self._guard(), self._connect() as db:
            rows = db.execute(
                "SELECT spec, answer FROM answers WHERE content_key = ? ORDER BY created, spec",
                (content_key(query),),
            ).fetchall()
        return [(spec, answer) for spec, answer in rows]

    def put(self, spec: str, query: Query, answer: str) -> None:
        """Store (or replace) the answer of `spec` to `query`."""
        with self._guard(), self._connect() as db, _transaction(db):
            db.execute(
                "INSERT OR REPLACE INTO answers (key, content_key, spec, question, answer, created) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (cache_key(spec, query), content_key(query), spec, query.name, answer, time.time()),
            )

    def delete(self, spec: str, query: Query) -> None:
        """Remove the answer of `spec` to `query` if stored."""
        with self._guard(), self._connect() as db, _transaction(db):
            db.execute("DELETE FROM answers WHERE key = ?", (cache_key(spec, query),))

    def delete_any(self, query: Query) -> None:
        """Remove every model's answer to `query`."""
        with self._guard(), self._connect() as db, _transaction(db):
            db.execute("DELETE FROM answers WHERE content_key = ?", (content_key(query),))

    def __len__(self) -> int:
        with self._guard(), self._connect() as db:
            return int(db.execute("SELECT COUNT(*) FROM answers").fetchone()[0])

    @contextmanager
    def _guard(self) -> Iterator[None]:
        try:
            yield
        except sqlite3.Error as exc:
            raise BackendError(f"{self.path}: LLM cache error ({exc})") from None


@contextmanager
def _transaction(db: sqlite3.Connection) -> Iterator[None]:
    # IMMEDIATE takes the write lock up front, so concurrent writers wait (busy timeout) instead of
    # failing on a lock upgrade.
    db.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        db.execute("ROLLBACK")
        raise
    db.execute("COMMIT")


class CachedLLM:
    """Serves stored answers, asks `inner` otherwise; stores only what `ask` reports as valid."""

    def __init__(self, inner: LLM, cache: AnswerCache):
        self.inner = inner
        self.cache = cache
        self.spec = inner.spec
        # The key may carry more than the spec (the offline reasoner's knowledge version).
        self.key_spec: str = getattr(inner, "cache_spec", inner.spec)
        self._served: set[str] = set()  # keys answered from the cache: nothing new to store
        self.hits = 0
        """Answers served from the cache so far (for reports)."""

    def answer(self, query: Query) -> str:
        stored = self.cache.get(self.key_spec, query)
        if stored is not None:
            self._served.add(cache_key(self.key_spec, query))
            self.hits += 1
            return stored
        return self.inner.answer(query)

    def remember(self, query: Query, answer: str) -> None:
        key = cache_key(self.key_spec, query)
        if key in self._served:
            return  # a cache hit validated again: writing it back would only take the lock
        self.cache.put(self.key_spec, query, answer)

    def forget(self, query: Query) -> None:
        self._served.discard(cache_key(self.key_spec, query))
        self.cache.delete(self.key_spec, query)


class ReplayLLM:
    """Answers only from the cache; a miss is a BackendError naming the question."""

    def __init__(self, cache: AnswerCache, source_spec: str | None = None):
        self.cache = cache
        self.source_spec = source_spec
        self.spec = "replay" if source_spec is None else f"replay:{source_spec}"

    def answer(self, query: Query) -> str:
        if self.source_spec is not None:
            stored = self.cache.get(self.source_spec, query)
            if stored is None:
                raise self._miss(query)
            return stored
        found = self.cache.get_any(query)
        if not found:
            raise self._miss(query)
        specs = sorted({spec for spec, _ in found})
        if len(specs) > 1:
            raise BackendError(
                f"LLM cache {self.cache.path} holds answers of several models to '{query.name}' "
                f"({', '.join(specs)}); choose one with --llm replay:SPEC"
            )
        return found[-1][1]

    def forget(self, query: Query) -> None:
        # An invalid stored answer must not be served again.
        if self.source_spec is None:
            self.cache.delete_any(query)
        else:
            self.cache.delete(self.source_spec, query)

    def _miss(self, query: Query) -> BackendError:
        which = "" if self.source_spec is None else f" from {self.source_spec}"
        subject = query.fields.get("task") or query.fields.get("action") or ""
        about = f" about '{subject}'" if subject else ""
        return BackendError(
            f"replay: LLM cache {self.cache.path} has no answer{which} to '{query.name}'{about}; "
            "record it first by running a real LLM with this cache"
        )
