"""Check that every citation of the repository's own documentation points at a section.

    .venv/bin/python benchmarks/check_doc_anchors.py [--root DIR] [--quiet]

The code cites its notes as ``docs/<file>.md#<anchor>`` for the pages of DOC_NAMES (design,
errata, commands, measurements, devices; also ``design.md#<anchor>`` without the folder, and
``../docs/...`` from a sub-folder's README),
in comments, docstrings and markdown. This script lists every such citation with its
file and line, computes the anchors that docs/*.md define (the GitHub slug of every
heading: lowercase, punctuation dropped, spaces to '-', a repeated slug numbered -1, -2,
...; and every explicit ``<a id="...">`` or ``<a name="...">``), and exits with status 1
naming each citation whose file or anchor does not exist. Inside docs/*.md a bare
``#<anchor>`` (as in "see #tolerance-floor" or a link ``(#euler-stability)``) cites the
same file. A reference to the file alone (``docs/design.md``) is checked for the file.

Standard library only; ``tests/test_docs.py`` runs it.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path
from typing import NamedTuple

DOC_NAMES = ("design", "errata", "commands", "measurements", "devices")
# folders that hold no source of the repository (tools' caches, environments, VCS)
SKIP_DIRS = {".git", ".venv", "venv", "__pycache__", ".pytest_cache", ".hypothesis", "node_modules",
             "build", "dist", ".mypy_cache", ".ruff_cache", ".tox", "out"}
MAX_BYTES = 5_000_000   # larger files are data, not prose

# docs/<name>.md#<anchor>, <name>.md#<anchor>, ../docs/<name>.md; any case, so that a capitalised
# name (a file that does not exist) is caught
CITATION = re.compile(r"(?<![A-Za-z0-9_])(?:\.\./)?(?:docs/)?(?P<name>(?:%s)\.md)(?:#(?P<anchor>[A-Za-z0-9_-]+))?"
                      % "|".join(DOC_NAMES), re.IGNORECASE)
# inside docs/*.md: "(#anchor)", " #anchor", "`#anchor`"
LOCAL = re.compile(r"(?:(?<=[\s(`])|^)#(?P<anchor>[a-z0-9][a-z0-9_-]*[a-z0-9])(?![A-Za-z0-9_-])")
HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.*?)[ \t]*#*[ \t]*$")
EXPLICIT = re.compile(r"<a\s+(?:[^>]*?\s)?(?:id|name)\s*=\s*[\"']([^\"']+)[\"']", re.IGNORECASE)
FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")


class Citation(NamedTuple):
    path: str      # relative to the root, with '/'
    line: int
    doc: str       # the cited file, relative to the root (docs/<name>.md as written)
    anchor: str    # '' when the file alone is cited

    def text(self) -> str:
        return self.doc + (f"#{self.anchor}" if self.anchor else "")


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: markup removed, lowercase, every character that is
    not a letter, digit, space, '-' or '_' dropped, each space turned into '-'."""
    text = re.sub(r"<[^>]+>", "", heading)                       # inline HTML
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)       # links and images: their text
    text = text.replace("`", "")
    text = text.strip().lower()
    text = "".join(ch for ch in text if ch.isalnum() or ch in " -_")
    return text.replace(" ", "-")


def _unfenced(lines: list[str]):
    """(line number, line) of the lines outside fenced code blocks."""
    fence = None
    for k, line in enumerate(lines, 1):
        m = FENCE.match(line)
        if m:
            mark = m.group(1)
            if fence is None:
                fence = mark[0] * 3
            elif mark.startswith(fence):
                fence = None
            continue
        if fence is None:
            yield k, line


def doc_anchors(path: Path) -> set[str]:
    """Every anchor a markdown file defines: heading slugs (numbered when repeated) and
    explicit <a id>/<a name>."""
    lines = path.read_text(encoding="utf-8").splitlines()
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    for _, line in _unfenced(lines):
        anchors.update(EXPLICIT.findall(line))
        m = HEADING.match(line)
        if m:
            slug = github_slug(m.group(2))
            if slug in seen:
                seen[slug] += 1
                anchors.add(f"{slug}-{seen[slug]}")
            else:
                seen[slug] = 0
                anchors.add(slug)
    return anchors


def _text_files(root: Path):
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS and not d.endswith(".egg-info"))
        for name in sorted(files):
            p = Path(folder) / name
            try:
                if p.is_symlink() or not p.is_file() or p.stat().st_size > MAX_BYTES:
                    continue
                data = p.read_bytes()
            except OSError:
                continue
            if b"\0" in data:
                continue   # binary
            try:
                yield p, data.decode("utf-8")
            except UnicodeDecodeError:
                continue


def find_citations(root: Path) -> list[Citation]:
    """Every citation of the docs/*.md pages of DOC_NAMES under ``root``, in file order."""
    out: list[Citation] = []
    for p, text in _text_files(root):
        rel = p.relative_to(root).as_posix()
        in_docs = rel.startswith("docs/") and rel.endswith(".md")
        lines = text.splitlines()
        numbered = _unfenced(lines) if in_docs else enumerate(lines, 1)
        for k, line in numbered:
            for m in CITATION.finditer(line):
                out.append(Citation(rel, k, f"docs/{m.group('name')}", m.group("anchor") or ""))
            if in_docs:
                for m in LOCAL.finditer(line):
                    out.append(Citation(rel, k, rel, m.group("anchor")))
    return out


def check(root: Path) -> tuple[list[Citation], list[tuple[Citation, str]]]:
    """(every citation, the dangling ones with the reason)."""
    docs = root / "docs"
    present = {f"docs/{p.name}": p for p in sorted(docs.glob("*.md"))} if docs.is_dir() else {}
    anchors = {name: doc_anchors(p) for name, p in present.items()}
    cites = find_citations(root)
    bad = []
    for c in cites:
        if c.doc not in present:
            bad.append((c, f"no file {c.doc}"))
        elif c.anchor and c.anchor not in anchors[c.doc]:
            bad.append((c, f"no heading or <a id> '{c.anchor}' in {c.doc}"))
    return cites, bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent,
                    help="the repository's root (default: the one holding this script)")
    ap.add_argument("--quiet", action="store_true", help="print only the dangling citations")
    args = ap.parse_args(argv)
    root = args.root.resolve()
    cites, bad = check(root)
    if not args.quiet:
        for c in cites:
            print(f"{c.path}:{c.line}: {c.text()}")
    for c, why in bad:
        print(f"DANGLING {c.path}:{c.line}: {c.text()}: {why}")
    files = len({c.path for c in cites})
    print(f"{len(cites)} citations in {files} files, {len(bad)} dangling")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
