"""Every citation in code and docs names something that exists in the repository (docs/architecture.md §9.4).

The convention: a document of ``docs/`` is cited by its file name (``docs/`` optional), followed by a
section or an entry of it:

* ``physics.md §3.3b``, ``physics.md §B.3b``, ``physics.md §A.1`` — a heading whose number is that token;
* ``physics.md Step 4.3`` — a heading ``Step 4.3`` (or ``3.4 Step 4``) of docs/physics.md;
* ``physics.md A6``, ``U22``, ``I5``, ``V1`` — an entry (an ``<a id="A6"></a>`` anchor) of docs/physics.md.
  Every such id anywhere, cited with or without the document name, must be an entry;
* ``docs/physics_decisions.md §4.2``, ``architecture.md §8`` — a heading of that document.

A ``§`` cites the last document named before it on the same line (or at the very end of the line before).
Without one, a ``§`` in a Markdown page cites that page's own headings, and a ``§`` in code is an error.
The paper and other publications are cited by their key, ``[ZLS24] §4.2``; those sections are not
checked. Markdown links to ``*.md`` files must point to a file that exists and, with a ``#fragment``, to
an anchor or a heading of it. The old references outside the repository (``../shared``, ``PHYSICS``,
``DESIGN §``, ``STYLE §``, ``ANCHORS``) must not appear.

Scanned: the tracked ``*.py``, ``*.md``, ``*.yaml``/``*.yml`` and ``*.sh`` files (not ``.venv``, ``runs``),
except this file, which quotes the forms it forbids.
"""
from __future__ import annotations

import os
import re
import subprocess
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SUFFIXES = (".py", ".md", ".yaml", ".yml", ".sh")
SKIP_DIRS = {".git", ".venv", "runs", "__pycache__", "node_modules", "build", "dist"}
SELF = Path(__file__).resolve()

#: a section number: 0, 3, 3.3b, B, B.3b, D.7, A.1
SEC = r"(?:\d+|[A-E])(?:\.\d+[a-z]?)*[a-z]?"
SEC_RE = re.compile(r"§\s?(" + SEC + r")(?:\s?[–-]\s?(" + SEC + r"))?")
#: a document qualifier: physics.md, docs/physics.md, ../physics.md, `docs/physics_decisions.md`
DOC_RE = re.compile(r"(?<![\w/.-])(?:\.\./|docs/)?([a-z][a-z0-9_]*)\.md\b")
#: a publication key directly before a §: [ZLS24] §4.2, [SGGP20 §4]
PAPER_SEC_RE = re.compile(r"\[[A-Z][A-Za-z+]*\d{2}[a-z]?\]?\s?(?=§)")
ID_RE = re.compile(r"(?<![\w./#-])([AUIV][1-9]\d?)(?![\w])")
STEP_RE = re.compile(r"(?:docs/)?physics\.md(?:\s+§" + SEC + r")?\s+Steps?\s+(\d+(?:\.\d+)?)"
                     r"(?:\s?[–-]\s?(\d+(?:\.\d+)?))?")
LINK_RE = re.compile(r"\[([^\]\n]*)\]\(([^)\s]+)\)")
ANCHOR_RE = re.compile(r'<a id="([^"]+)"></a>')
FORBIDDEN = [
    (re.compile(r"\bPHYSICS\b"), "PHYSICS (outside the repository): cite docs/physics.md"),
    (re.compile(r"\b(?:DESIGN|STYLE)\b(?:\.md)?`?\s*§"), "DESIGN/STYLE § (outside the repository): cite docs/architecture.md"),
    (re.compile(r"\b(?:DESIGN|STYLE|ANCHORS|PAPER)\.md\b"), "a document outside the repository"),
    (re.compile(r"\bANCHORS\b"), "ANCHORS (outside the repository)"),
    (re.compile(r"(?:\.\./|/work/)shared\b"), "../shared (outside the repository)"),
    (re.compile(r"\bApp(?:\.|endix)\s+A\.\d"), "an appendix without its document: cite physics.md §A.N"),
]


def _tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
        files = [ROOT / p for p in out.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError):
        files = []
        for d, dirs, names in os.walk(ROOT):
            dirs[:] = [x for x in dirs if x not in SKIP_DIRS]
            files += [Path(d) / n for n in names]
    keep = []
    for f in files:
        rel = f.relative_to(ROOT)
        if f.suffix not in SUFFIXES or any(part in SKIP_DIRS for part in rel.parts) or f.resolve() == SELF:
            continue
        if f.is_file():
            keep.append(f)
    return sorted(keep)


def github_slug(text: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces → hyphens."""
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    text = LINK_RE.sub(lambda m: m.group(1), text)
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


class Doc:
    """The citable targets of one Markdown file: section numbers, steps, anchors, heading slugs."""

    def __init__(self, path: Path):
        self.path = path
        self.sections: set[str] = set()
        self.steps: set[str] = set()
        self.anchors: set[str] = set()
        fence = False
        for line in path.read_text(encoding="utf-8").splitlines():
            if line.lstrip().startswith("```"):
                fence = not fence
            self.anchors.update(ANCHOR_RE.findall(line))
            m = re.match(r"#{1,6}\s+(.*)", line)
            if fence or not m:
                continue
            head = ANCHOR_RE.sub("", m.group(1)).strip()
            self.anchors.add(github_slug(head))
            tok = head.split()[0].rstrip(".") if head.split() else ""
            if re.fullmatch(SEC, tok):
                self.sections.add(tok)
            s = re.match(r"(?:" + SEC + r"\.?\s+)?Step\s+(\d+(?:\.\d+)?)\b", head)
            if s:
                self.steps.add(s.group(1))

    @property
    def ids(self) -> set[str]:
        return {a for a in self.anchors if re.fullmatch(r"[AUIV]\d+", a)}


@lru_cache(maxsize=None)
def doc(path: Path) -> Doc | None:
    return Doc(path) if path.is_file() else None


def resolve_doc(name: str) -> Path | None:
    """docs/<name>.md, or <name>.md at the top level."""
    for cand in (DOCS / f"{name}.md", ROOT / f"{name}.md"):
        if cand.is_file():
            return cand
    return None


def _rel(path: Path):
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def _strip_links(line: str, src: Path, errors: list[str], where: str) -> str:
    """Check the Markdown links of a line; return the line with each link replaced by its text."""
    def check(m):
        text, target = m.group(1), m.group(2)
        if re.match(r"[a-z]+:", target):
            return text
        path, _, frag = target.partition("#")
        if path and not path.endswith(".md"):
            return text
        dest = (src.parent / path).resolve() if path else src
        d = doc(dest)
        if d is None:
            errors.append(f"{where}: link to a missing file {target!r}")
        elif frag and frag not in d.anchors:
            errors.append(f"{where}: link {target!r}: no anchor or heading #{frag} in {_rel(dest)}")
        return text
    return LINK_RE.sub(check, line)


def _qualifiers(line: str):
    """(position, end, Doc or 'unknown:<name>') of every document named on a line."""
    out = []
    for m in DOC_RE.finditer(line):
        p = resolve_doc(m.group(1))
        out.append((m.start(), m.end(), doc(p) if p else f"unknown:{m.group(0)}"))
    return out


def _ends_with_qualifier(line: str):
    stripped = re.sub(r"[\s`*\"'(),;:]+$", "", line)
    qs = _qualifiers(stripped)
    return qs[-1][2] if qs and qs[-1][1] == len(stripped) else None


def check_file(path: Path, physics: Doc) -> list[str]:
    errors: list[str] = []
    rel = _rel(path)
    is_md = path.suffix == ".md"
    own = doc(path) if is_md else None
    carry = None
    fence = False
    for n, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        where = f"{rel}:{n}"
        for rx, why in FORBIDDEN:
            if rx.search(raw) and not (rx.pattern.startswith(r"\bApp") and path == physics.path):
                errors.append(f"{where}: {why}: {raw.strip()[:120]}")
        if is_md and raw.lstrip().startswith("```"):
            fence = not fence
        line = _strip_links(raw, path, errors, where) if is_md and not fence else raw
        line = ANCHOR_RE.sub("", line)
        quals = _qualifiers(line)
        papers = [m.end() for m in PAPER_SEC_RE.finditer(line)]
        for m in SEC_RE.finditer(line):
            if m.start() in papers:
                continue
            before = [q for q in quals if q[1] <= m.start()]
            target = before[-1][2] if before else carry
            if target is None:
                target = own
            if target is None:
                errors.append(f"{where}: §{m.group(1)} cites no document (write physics.md §{m.group(1)})")
                continue
            if isinstance(target, str):
                errors.append(f"{where}: §{m.group(1)} cites a document that does not exist ({target[8:]})")
                continue
            for sec in filter(None, m.groups()):
                if sec not in target.sections:
                    errors.append(f"{where}: §{sec}: no such heading in {_rel(target.path)}")
        for m in STEP_RE.finditer(line):
            for st in filter(None, m.groups()):
                if st not in physics.steps:
                    errors.append(f"{where}: Step {st}: no such step heading in docs/physics.md")
        for m in ID_RE.finditer(line):
            if m.group(1) not in physics.ids:
                errors.append(f"{where}: {m.group(1)}: no such entry in docs/physics.md")
        carry = _ends_with_qualifier(line)
    return errors


def test_physics_reference_has_every_id():
    """docs/physics.md defines the entries A1–A17, U1–U4, U9–U26, I1–I6, V1–V6 and the cited sections."""
    physics = doc(DOCS / "physics.md")
    assert physics is not None, "docs/physics.md is missing"
    want = {f"A{i}" for i in range(1, 18)} | {f"U{i}" for i in (*range(1, 5), *range(9, 27))} | \
        {f"I{i}" for i in range(1, 7)} | {f"V{i}" for i in range(1, 7)}
    assert want <= physics.ids, sorted(want - physics.ids)
    for sec in ("0", "1.1", "1.2", "2", "3", "3.3b", "4", "5", "B", "B.3b", "C", "D", "D.7", "6", "E", "A.1"):
        assert sec in physics.sections, sec


@pytest.mark.parametrize("doc_name", ["physics_decisions.md", "test_plan.md"])
def test_decision_and_test_plan_pages_link_into_the_physics_reference(doc_name):
    text = (DOCS / doc_name).read_text(encoding="utf-8")
    assert re.search(r"\]\(physics\.md(#[^)]*)?\)", text), f"docs/{doc_name} has no link into physics.md"


def test_every_citation_resolves():
    physics = doc(DOCS / "physics.md")
    assert physics is not None, "docs/physics.md is missing"
    files = _tracked_files()
    assert len(files) > 50, "the scan found almost no files"
    errors = [e for f in files for e in check_file(f, physics)]
    assert not errors, f"{len(errors)} unresolved citations:\n" + "\n".join(errors[:200])


def test_checker_catches_bad_citations(tmp_path):
    """The checker is not vacuous: each kind of bad citation is reported."""
    physics = doc(DOCS / "physics.md")
    assert physics is not None
    bad = tmp_path / "bad.py"
    good = tmp_path / "good.py"
    bad.write_text("# physics.md §9.9\n# physics.md A18\n# see §B.2\n# PHYSICS §B\n# DESIGN §8\n"
                   "# physics.md Step 9\n# nowhere.md §1\n", encoding="utf-8")
    good.write_text("# physics.md §3.3b, §B.3b and Step 4.3; physics.md A6, U22\n# [ZLS24] §4.2\n"
                    "# docs/physics_decisions.md §4.2\n", encoding="utf-8")
    errs_bad = check_file(bad, physics)
    errs_good = check_file(good, physics)
    assert not errs_good, errs_good
    for token in ("§9.9", "A18", "§B.2 cites no document", "PHYSICS", "DESIGN", "Step 9", "nowhere.md"):
        assert any(token in e for e in errs_bad), (token, errs_bad)
