"""Every relative link and image in README.md and the docs pages points at a file tracked in git (not just one on
this disk), resolved from the page's own folder."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path, PurePosixPath

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = (README, *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "results").glob("**/README.md")))
"""README.md, the docs pages and the results index pages (generated results.md files are not pages)."""

_FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)
_INLINE_CODE = re.compile(r"`[^`\n]*`")
_INLINE = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+(?:\"[^\"]*\"|'[^']*'))?\s*\)")
_REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.M)
_HTML = re.compile(r"<(?:img|a|source)\b[^>]*?\b(?:src|href)\s*=\s*[\"']([^\"']+)[\"']", re.I)


def relative_targets(text: str) -> list[str]:
    """The relative link/image targets of a Markdown text (fragments and titles stripped; code ignored)."""
    text = _INLINE_CODE.sub("", _FENCE.sub("", text))
    found = [m.group(1) for pattern in (_INLINE, _REFERENCE, _HTML) for m in pattern.finditer(text)]
    out = []
    for target in found:
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith(("#", "//")):
            continue  # http(s):, mailto:, in-page anchors, protocol-relative URLs
        path = target.split("#", 1)[0].split("?", 1)[0]
        if path:
            out.append(path)
    return out


def tracked_files() -> set[str]:
    """Paths tracked in the git checkout holding this file (skips the test outside one)."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed: cannot tell which files are tracked")
    res = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--show-toplevel"], capture_output=True, text=True)
    if res.returncode != 0 or Path(res.stdout.strip()).resolve() != ROOT:
        pytest.skip("not a git checkout of the project (e.g. an sdist or installed copy): nothing to compare with")
    res = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, text=True, check=True)
    return {p for p in res.stdout.split("\0") if p}


def test_parser_finds_every_link_form():
    text = """
![img](docs/a.png) [doc](docs/b.md#section) [t](docs/c.md "title") [web](https://x.org/y) [anchor](#usage)
[ref]: docs/d.md
<img src="docs/e.gif" width=300> [nested [brackets]](docs/f.md)
```
[in code](docs/not_a_link.md)
```
`[inline](docs/nor_this.md)`
"""
    assert relative_targets(text) == ["docs/a.png", "docs/b.md", "docs/c.md", "docs/f.md", "docs/d.md", "docs/e.gif"]


def _missing(page: Path, tracked: set[str]) -> list[str]:
    missing = []
    base = PurePosixPath(page.parent.relative_to(ROOT).as_posix())
    for target in dict.fromkeys(relative_targets(page.read_text(encoding="utf-8"))):
        path = PurePosixPath(target.replace("%20", " "))
        if path.is_absolute():
            missing.append(f"{target} (absolute path)")
            continue
        parts: list[str] = [p for p in base.parts if p != "."]
        for part in path.parts:
            if part == "..":
                if not parts:
                    break
                parts.pop()
            elif part != ".":
                parts.append(part)
        else:
            rel = "/".join(parts)
            if rel in tracked or any(f.startswith(rel + "/") for f in tracked):  # a file, or a folder of tracked files
                continue
        missing.append(target)
    return missing


def test_readme_links_point_at_tracked_files():
    tracked = tracked_files()
    assert relative_targets(README.read_text(encoding="utf-8")), \
        "README.md has no relative links: the parser is broken or the README lost its figures"
    missing = _missing(README, tracked)
    assert not missing, f"README.md links to files not tracked in git: {missing}"


@pytest.mark.parametrize("page", PAGES[1:], ids=[p.relative_to(ROOT).as_posix() for p in PAGES[1:]])
def test_docs_links_point_at_tracked_files(page):
    missing = _missing(page, tracked_files())
    assert not missing, f"{page.relative_to(ROOT)} links to files not tracked in git: {missing}"


def test_readme_links_every_docs_page():
    targets = set(relative_targets(README.read_text(encoding="utf-8")))
    pages = {p.relative_to(ROOT).as_posix() for p in PAGES[1:] if p.parent == ROOT / "docs"}
    assert pages <= targets, f"README.md does not link {sorted(pages - targets)}"
