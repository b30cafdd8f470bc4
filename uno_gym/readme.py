"""Generated README blocks: text between ``<!-- KEY:start -->`` and ``<!-- KEY:end -->`` is rewritten from
committed result files, so no result table in README is ever typed by hand. The blocks themselves are built by
the jobs that own their numbers (``uno-gym study report``, ``python -m uno_gym.agents.report.headline``, ...)."""

from __future__ import annotations

import re
from pathlib import Path


def markers(key: str) -> tuple[str, str]:
    """The start/end comment lines that fence the generated block ``key`` (e.g. ``study:Drive-v0``)."""
    return f"<!-- {key}:start -->", f"<!-- {key}:end -->"


def replace_block(readme: str | Path, key: str, section: str) -> None:
    """Replace the text between the markers of ``key`` in ``readme`` with ``section``; ValueError if absent."""
    start, end = markers(key)
    text = Path(readme).read_text()
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise ValueError(f"{readme} has no block {key!r}: add the two lines {start!r} and {end!r} where the "
                         "generated text should go")
    body = section if section.endswith("\n") else section + "\n"
    Path(readme).write_text(pattern.sub(lambda _: f"{start}\n{body}{end}", text, count=1))
