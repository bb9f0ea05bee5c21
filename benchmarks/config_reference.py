"""Print every setting as a Markdown table: its flag, its default and its docstring.

    python benchmarks/config_reference.py > /tmp/settings.md

`ashita run --help` shows the same flags grouped by config class.
"""

from __future__ import annotations

from ashita.cli.flags import flag_name, settings_leaves
from ashita.config_tree import to_json


def reference() -> str:
    lines = ["| flag | default | what it sets |", "|---|---|---|"]
    for leaf in settings_leaves():
        default = to_json(leaf.value)
        flag = flag_name(leaf.path, negative=leaf.value is True)
        if leaf.type is bool:
            flag = f"{flag_name(leaf.path)} / {flag_name(leaf.path, negative=True)}"
        doc = " ".join(leaf.doc.split()).replace("|", "\\|")
        lines.append(f"| `{flag}` | `{'none' if default is None else default}` | {doc} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(reference(), end="")
