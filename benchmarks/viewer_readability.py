"""Readability of a viewer page in headless Chromium: edge crossings and labels shown vs hover-only.

    python benchmarks/viewer_readability.py OUT/viewer.html [--size 1000,700 --size 1600,900]
        [--shots DIR]

OUT/viewer.html is what `ashita demo`, `ashita run` or `ashita view OUT` write. Per window size it
prints, from the page's own status (the home view, nothing selected): edge crossings on screen
(item -> subtask edges among themselves, subtask -> task edges among themselves, all stacked edges
together), and labels drawn vs left to the tooltip, per layer. Needs Debian's `chromium`.
"""

from __future__ import annotations

import argparse
import html
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        sys.exit("viewer_readability: chromium not found (apt-get install -y chromium)")
    return found


def page_status(page: Path, size: str, shot: Path | None = None) -> dict:
    """The page's status object at one window size (and a screenshot when `shot` is given)."""
    with tempfile.TemporaryDirectory() as profile:
        base = [
            chromium(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--no-first-run",
            "--disable-background-networking",
            f"--user-data-dir={profile}",
            "--virtual-time-budget=2000",
            f"--window-size={size}",
        ]
        done = subprocess.run(
            [*base, "--dump-dom", page.resolve().as_uri()],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
        if shot is not None:
            subprocess.run(
                [*base, f"--screenshot={shot}", page.resolve().as_uri()],
                capture_output=True,
                timeout=120,
                check=True,
            )
    match = re.search(r'<pre id="ashita-status"[^>]*>(.*?)</pre>', done.stdout, re.S)
    if match is None:
        sys.exit(f"viewer_readability: no status in {page}")
    return json.loads(html.unescape(match.group(1)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("page", type=Path, help="a viewer.html")
    parser.add_argument("--size", action="append", help="window size W,H (repeatable)")
    parser.add_argument("--shots", type=Path, help="write a screenshot per size into this folder")
    args = parser.parse_args(argv)
    sizes = args.size or ["1000,700", "1600,900"]
    if args.shots:
        args.shots.mkdir(parents=True, exist_ok=True)
    for size in sizes:
        shot = args.shots / f"viewer-{size.replace(',', 'x')}.png" if args.shots else None
        status = page_status(args.page, size, shot)
        labels, crossings = status["labels"], status.get("crossings", {})
        print(
            json.dumps(
                {
                    "size": size,
                    "crossings": crossings,
                    "labels_shown": labels["labelled"],
                    "labels_hover_only": labels["unlabelled"],
                    "label_overlaps": labels["overlaps"],
                    "by_layer": labels.get("byLayer"),
                    "ok": status["ok"],
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
