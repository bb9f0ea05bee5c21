"""Derive the offline reasoner's bddl knowledge and kind tables from the BEHAVIOR-1K `bddl` package.

Source: `bddl` 3.6.0 on PyPI (BEHAVIOR-1K activity definitions, MIT licence, (c) Stanford Vision and
Learning Lab). Get it with `pip download --no-deps bddl==3.6.0` and run

    python tools/build_knowledge.py bddl-3.6.0.tar.gz

It reads `bddl/activity_definitions/*/problem0.bddl` (objects as WordNet synsets, initial and goal
conditions), `bddl/generated_data/synsets.csv` (synset properties: cleaning tool, heat source, ...),
`output_hierarchy.json` (the synset hierarchy) and `category_mapping.csv` (object category ->
synset), and writes

- `src/ashita/backends/llm/knowledge/bddl.json` (`ashita.knowledge/1`): one activity per problem,
  its goal conditions turned into subtasks ("not covered mirror dust" -> "wipe the dust off the
  mirror" with the activity's cleaning tools as supporting items; "inside A B" -> "put the A in the
  B"; ...), ordered open -> prepare -> fill -> place -> cook -> switch -> clean -> close. Items are
  everyday names (category names where bddl has them); the first item of a subtask is its target.
- `src/ashita/text/kinds_bddl.json`: names -> synset and synset -> hypernyms, for `ashita.text.kinds`.

Deterministic: the same sdist gives byte-identical files. Only the standard library is used.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import re
import sys
import tarfile
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KNOWLEDGE_OUT = ROOT / "src/ashita/backends/llm/knowledge/bddl.json"
KINDS_OUT = ROOT / "src/ashita/text/kinds_bddl.json"
PROVENANCE = (
    "Derived by tools/build_knowledge.py from bddl 3.6.0 (BEHAVIOR-1K activity definitions, "
    "https://pypi.org/project/bddl/, MIT licence, Copyright (c) Stanford Vision and Learning Lab): "
    "activity_definitions/*/problem0.bddl goal conditions -> subtasks; generated_data synset tables "
    "-> item names and tool roles."
)
# Not things a step acts on: the agent, the building, the outdoors.
_NOT_ITEMS = frozenset(
    "agent.n.01 floor.n.01 wall.n.01 ceiling.n.01 room.n.01 driveway.n.01 lawn.n.01 "
    "ground.n.01 sky.n.01 grass.n.01".split()
)
_STATE_PREFIXES = frozenset(
    "cooked diced half sliced melted raw frozen chopped ground whole toasted".split()
)
_SUBSTANCE_TYPES = frozenset({"liquid", "particles", "visualSubstance", "physicalSubstance"})
# Step order: fetch and open before use, switch off and close last.
_ORDER = {
    "open": 0,
    "slice": 1,
    "fill": 2,
    "place": 3,
    "contain": 3,
    "cover": 4,
    "cook": 5,
    "soak": 5,
    "fold": 6,
    "switch_on": 6,
    "clean": 7,
    "take_out": 8,
    "switch_off": 9,
    "close": 9,
}


# ---------------------------------------------------------------------------------------- reading


def _members(archive: Path) -> dict[str, bytes]:
    wanted = re.compile(
        r"bddl/(activity_definitions/[^/]+/problem0\.bddl|generated_data/(synsets\.csv|"
        r"output_hierarchy\.json|category_mapping\.csv))$"
    )
    files: dict[str, bytes] = {}
    with tarfile.open(archive) as tar:
        for member in tar.getmembers():
            m = wanted.search(member.name)
            if m and member.isfile():
                handle = tar.extractfile(member)
                assert handle is not None
                files[m.group(1)] = handle.read()
    return files


def _tokens(text: str) -> list[str]:
    text = re.sub(r";[^\n]*", " ", text)
    return re.findall(r"\(|\)|[^\s()]+", text)


def _parse(tokens: list[str]) -> list:
    stack: list[list] = [[]]
    for tok in tokens:
        if tok == "(":
            stack.append([])
        elif tok == ")":
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok)
    return stack[0]


def _section(tree: list, name: str) -> list:
    problem = tree[0]
    for part in problem:
        if isinstance(part, list) and part and part[0] == name:
            return part[1:]
    return []


def _synset_of(term: str) -> str:
    """`?mug.n.04_1` / `mug.n.04_1` / `?mug.n.04` -> `mug.n.04`."""
    term = term.lstrip("?")
    return re.sub(r"_\d+$", "", term)


# ------------------------------------------------------------------------------------------ names


class Names:
    def __init__(self, synsets_csv: bytes, categories_csv: bytes, hierarchy: dict):
        self.props: dict[str, dict[str, str]] = {}
        for row in csv.DictReader(io.StringIO(synsets_csv.decode())):
            self.props[row["synset"]] = row
        by_synset: dict[str, list[str]] = defaultdict(list)
        for row in csv.DictReader(io.StringIO(categories_csv.decode())):
            if row.get("synset") and row.get("category"):
                by_synset[row["synset"]].append(row["category"])
        self.categories = {s: sorted(set(c)) for s, c in by_synset.items()}
        self.parents: dict[str, set[str]] = defaultdict(set)

        def walk(node: dict, parent: str | None) -> None:
            name = node["name"]
            if parent is not None:
                self.parents[name].add(parent)
            for child in node.get("children", []):
                walk(child, name)

        walk(hierarchy, None)

    def readable(self, synset: str) -> str:
        lemma = synset.split(".")[0]
        parts = lemma.split("__")
        while len(parts) > 1 and parts[0] in _STATE_PREFIXES:
            parts = parts[1:]  # cooked__diced__steak -> steak: the state is the step's business
        if len(parts) < len(lemma.split("__")):
            lemma = "__".join(parts)
            synset = f"{lemma}.n.01" if f"{lemma}.n.01" in self.props else synset
        cats = [c for c in self.categories.get(synset, []) if re.fullmatch(r"[a-z_]+", c)]
        lemma_words = lemma.replace("__", " ").replace("_", " ")
        if cats:
            # The shortest everyday category name, if it is not longer than the lemma.
            best = min(cats, key=lambda c: (len(c.split("_")), len(c), c)).replace("_", " ")
            if len(best.split()) <= len(lemma_words.split()):
                return best
        return lemma_words

    def substance(self, synset: str) -> bool:
        return self.props.get(synset, {}).get("objectType", "") in _SUBSTANCE_TYPES

    def has(self, synset: str, prop: str) -> bool:
        return self.props.get(synset, {}).get(prop, "0") == "1"


# ----------------------------------------------------------------------------------- conversion


def _atoms(
    expr, negated: bool = False, out: list | None = None, quantified: bool = False
) -> list[tuple[bool, list[str]]]:
    """Flatten a goal formula into (negated, [predicate, args...]) literals (quantifiers opened;
    a negated relation inside a quantifier is a constraint on the choice, not a step: dropped)."""
    out = [] if out is None else out
    if not isinstance(expr, list) or not expr:
        return out
    head = expr[0]
    if head in ("and",):
        for sub in expr[1:]:
            _atoms(sub, negated, out, quantified)
    elif head in ("or",):
        if len(expr) > 1:
            _atoms(expr[1], negated, out, quantified)  # the first way of satisfying it
    elif head == "not":
        _atoms(expr[1], not negated, out, quantified)
    elif head in ("forall", "exists", "forn", "fornpairs", "forpairs", "imply"):
        _atoms(expr[-1], negated, out, True)
    elif all(isinstance(a, str) for a in expr):
        if not (negated and quantified and len(expr) == 3):
            out.append((negated, list(expr)))
    return out


def _steps(literals, objects: list[str], names: Names, init: set[tuple[str, ...]]) -> list[dict]:
    def name(s: str) -> str:
        return names.readable(s)

    def item(s: str) -> bool:
        return s not in _NOT_ITEMS and not names.substance(s)

    tools = {
        "clean": [o for o in objects if names.has(o, "particleRemover") and item(o)],
        "heat": [o for o in objects if names.has(o, "heatSource") and item(o)],
        "cold": [o for o in objects if names.has(o, "coldSource") and item(o)],
        "slicer": [o for o in objects if names.has(o, "slicer") and item(o)],
        "source": [o for o in objects if names.has(o, "particleSource") and item(o)],
    }
    steps: list[dict] = []
    for negated, (pred, *args) in literals:
        syn = [_synset_of(a) for a in args]
        if any(s.startswith("agent") for s in syn):
            continue
        n = [name(s) for s in syn]
        kind, text, targets, support = None, None, [], []
        if pred in ("inside", "ontop", "nextto", "under", "overlaid", "draped", "attached"):
            if len(syn) != 2 or syn[0] == syn[1]:
                continue
            a, b = n
            if negated:
                if (pred, *syn) not in init:
                    continue  # "not inside A B" without A starting in B: a constraint, not a step
                if pred == "inside":
                    kind, text = "take_out", f"take the {a} out of the {b}"
                elif pred in ("ontop", "draped", "overlaid"):
                    kind, text = "take_out", f"take the {a} off the {b}"
                else:
                    continue
            else:
                kind = "place"
                text = {
                    "inside": f"put the {a} in the {b}",
                    "ontop": f"put the {a} on the {b}",
                    "nextto": f"put the {a} next to the {b}",
                    "under": f"put the {a} under the {b}",
                    "overlaid": f"spread the {a} over the {b}",
                    "draped": f"drape the {a} over the {b}",
                    "attached": f"attach the {a} to the {b}",
                }[pred]
            targets, support = [syn[0]], [syn[1]]
            if names.substance(syn[0]):  # a substance is put in or on something: act on that
                targets, support = [syn[1]], []
        elif pred == "covered" and len(syn) == 2:
            thing, stuff = syn
            if negated:
                kind = "clean"
                if stuff.startswith("water"):
                    text = f"dry the {n[0]}"
                elif stuff.startswith(("dust", "dirt", "debris", "mud")):
                    text = f"wipe the {n[1]} off the {n[0]}"
                else:
                    text = f"clean the {n[1]} off the {n[0]}"
                targets = [thing]
                support = [t for t in tools["clean"] if t != thing][:2]
            else:
                kind, text = "cover", f"spread the {n[1]} on the {n[0]}"
                targets = [thing]
        elif pred in ("filled", "contains", "insource") and len(syn) == 2 and not negated:
            vessel, stuff = syn
            if pred == "filled":
                kind, text = "fill", f"fill the {n[0]} with {n[1]}"
            else:
                kind, text = "contain", f"put the {n[1]} in the {n[0]}"
            targets = [vessel]
            if stuff.startswith("water"):
                support = [t for t in tools["source"] if t != vessel][:1]
        elif pred == "saturated" and len(syn) == 2 and not negated:
            kind, text = "soak", f"soak the {n[0]} in {n[1]}"
            targets = [syn[0]]
        elif len(syn) == 1:
            s, x = syn[0], n[0]
            table = {
                ("cooked", False): ("cook", f"cook the {x}", tools["heat"]),
                ("hot", False): ("cook", f"heat the {x}", tools["heat"]),
                ("frozen", False): ("cook", f"freeze the {x}", tools["cold"]),
                ("open", False): ("open", f"open the {x}", []),
                ("open", True): ("close", f"close the {x}", []),
                ("toggled_on", False): ("switch_on", f"turn on the {x}", []),
                ("toggled_on", True): ("switch_off", f"turn off the {x}", []),
                ("sliced", False): ("slice", f"slice the {x}", tools["slicer"]),
                ("diced", False): ("slice", f"dice the {x}", tools["slicer"]),
                ("folded", False): ("fold", f"fold the {x}", []),
                ("unfolded", False): ("fold", f"unfold the {x}", []),
                ("on_fire", False): ("switch_on", f"light the {x}", []),
                ("hot", True): ("cook", f"let the {x} cool down", []),
                ("frozen", True): ("cook", f"thaw the {x}", []),
            }
            hit = table.get((pred, negated))
            if hit is None:
                continue
            kind, text, tool_list = hit
            targets = [s]
            support = [t for t in tool_list if t != s][:1]
        if kind is None or text is None:
            continue
        items = [s for s in [*targets, *support] if item(s)]
        if not items or not item(targets[0]):
            continue
        steps.append(
            {
                "kind": kind,
                "description": text,
                "items": list(dict.fromkeys(name(s) for s in items)),
            }
        )
    # Merge identical steps (quantified goals repeat them), keep first appearance, sort by phase.
    unique: dict[str, dict] = {}
    for step in steps:
        unique.setdefault(step["description"], step)
    ordered = sorted(unique.values(), key=lambda st: _ORDER[st["kind"]])
    return [{"description": st["description"], "items": st["items"]} for st in ordered]


def _activity_texts(folder: str) -> tuple[str, list[str]]:
    words = folder.replace("_", " ").lower().split()
    name = " ".join(words)
    aliases = []
    if words and words[0].endswith("ing") and len(words[0]) > 5:
        verb = _imperative(words[0])
        rest = words[1:]
        aliases.append(" ".join([verb, *rest]))
        if rest and rest[0] not in ("a", "an", "the", "up", "out", "off", "in", "for", "to"):
            aliases.append(" ".join([verb, "the", *rest]))
    return name, [a for a in aliases if a != name]


def _imperative(gerund: str) -> str:
    stem = gerund[:-3]
    if len(stem) > 3 and stem[-1] == stem[-2] and stem[-1] not in "ls":
        return stem[:-1]  # putting -> put, shopping -> shop
    if stem.endswith(("ak", "ok", "at", "iv", "ar", "ov", "uc", "az", "as", "ag", "ip", "ed")):
        return stem + "e"  # baking -> bake, making -> make (approximate, see docs)
    return stem


def build(archive: Path) -> tuple[dict, dict]:
    files = _members(archive)
    names = Names(
        files["generated_data/synsets.csv"],
        files["generated_data/category_mapping.csv"],
        json.loads(files["generated_data/output_hierarchy.json"]),
    )
    activities = []
    items: dict[str, set[str]] = {}
    places: set[str] = set()
    used_synsets: set[str] = set()
    for key in sorted(k for k in files if k.startswith("activity_definitions/")):
        folder = key.split("/")[1]
        tree = _parse(_tokens(files[key].decode()))
        objects_part = _section(tree, ":objects")
        objects = sorted({_synset_of(t) for t in objects_part if isinstance(t, str) and "." in t})
        rooms = sorted(
            {
                lit[2]
                for lit in _section(tree, ":init")
                if isinstance(lit, list) and len(lit) == 3 and lit[0] == "inroom"
            }
        )
        goal = _section(tree, ":goal")
        literals = _atoms(goal[0]) if goal else []
        init = {
            tuple([lit[0], *(_synset_of(a) for a in lit[1:])])
            for lit in _section(tree, ":init")
            if isinstance(lit, list) and lit and all(isinstance(a, str) for a in lit)
        }
        steps = _steps(literals, objects, names, init)
        if not steps:
            continue
        name, aliases = _activity_texts(folder)
        for step in steps:
            for it in step["items"]:
                items.setdefault(it, set())
        for negated, (pred, *args) in literals:
            if pred in ("inside", "ontop") and not negated and len(args) == 2:
                places.add(names.readable(_synset_of(args[1])))
        used_synsets.update(o for o in objects if o not in _NOT_ITEMS)
        activities.append(
            {
                "name": name,
                "aliases": aliases,
                "source": f"bddl:{folder}",
                "rooms": rooms,
                "subtasks": steps,
            }
        )
    # Names must be unique across activities.
    seen: set[str] = set()
    unique_acts = []
    for act in activities:
        if act["name"] in seen:
            continue
        seen.add(act["name"])
        unique_acts.append(act)
    knowledge = {
        "format": "ashita.knowledge/1",
        "source": "bddl",
        "about": PROVENANCE,
        "licence": "MIT (bddl / BEHAVIOR-1K); derived file, regenerate with tools/build_knowledge.py",
        "activities": unique_acts,
        "items": {it: [] for it in sorted(items)},
        "places": sorted(p for p in places if p in items),
    }
    # Kinds: every synset named by an activity or category, its readable name, its parents.
    kind_synsets = set(used_synsets) | set(names.categories)
    closure: set[str] = set()
    todo = [s for s in sorted(kind_synsets)]
    while todo:
        s = todo.pop()
        if s in closure:
            continue
        closure.add(s)
        todo.extend(sorted(names.parents.get(s, ())))
    kinds = {
        "format": "ashita.kinds/1",
        "about": PROVENANCE.replace("goal conditions -> subtasks; ", ""),
        "licence": "MIT (bddl / BEHAVIOR-1K); derived file, regenerate with tools/build_knowledge.py",
        "names": {
            n: s
            for s in sorted(names.categories)
            for n in sorted({c.replace("_", " ") for c in names.categories[s]})
            if re.fullmatch(r"[a-z ]+", n)
        },
        "lemmas": {
            s: s.split(".")[0].replace("__", " ").replace("_", " ") for s in sorted(closure)
        },
        "parents": {s: sorted(names.parents[s]) for s in sorted(closure) if names.parents.get(s)},
    }
    return knowledge, kinds


def _dump(value: dict, path: Path) -> None:
    text = json.dumps(
        value, ensure_ascii=False, indent=None, separators=(",", ":"), sort_keys=False
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "sdist", type=Path, help="bddl-3.6.0.tar.gz (pip download --no-deps bddl==3.6.0)"
    )
    args = parser.parse_args(argv)
    if not args.sdist.is_file():
        print(f"error: {args.sdist}: no such file", file=sys.stderr)
        return 2
    knowledge, kinds = build(args.sdist)
    _dump(knowledge, KNOWLEDGE_OUT)
    _dump(kinds, KINDS_OUT)
    print(
        f"{len(knowledge['activities'])} activities, {len(knowledge['items'])} items -> "
        f"{KNOWLEDGE_OUT.relative_to(ROOT)} ({KNOWLEDGE_OUT.stat().st_size} bytes); "
        f"{len(kinds['lemmas'])} synsets -> {KINDS_OUT.relative_to(ROOT)} ({KINDS_OUT.stat().st_size} bytes)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
