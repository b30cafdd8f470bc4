"""The study's store: one writer per output folder (a lock), the crash-safe episode log, and assembly.

The main process appends each finished episode to an append-only JSONL log (``fsync`` per line), so a killed
run loses at most the episodes in flight and ``--resume`` continues where it stopped.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path


# ---------------------------------------------------------------------- one writer per output folder
class OutputLock:
    """An exclusive ``flock`` on ``DIR/.lock`` for a run's lifetime, so two runs never append to one log.

    The kernel drops the lock when its process dies, so a killed run never leaves a stale lock behind.
    """

    def __init__(self, out_dir: str | Path) -> None:
        self.path = Path(out_dir) / ".lock"
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ValueError(f"another run (pid {holder}) is writing to {self.path.parent}; "
                             "wait for it to finish, or use another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the flock
            self._fd = None


# ---------------------------------------------------------------------- the crash-safe log
class EpisodeLog:
    """Append-only JSONL of finished episodes, one ``fsync``ed line each; tolerant of a torn last line."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[tuple[str, str, int], dict]:
        """Finished episodes by (condition, front-end, seed); cuts a torn last line off the file."""
        if not self.path.exists():
            return {}
        raw = self.path.read_bytes()
        end = raw.rfind(b"\n") + 1
        if end < len(raw):  # the run died mid-write: drop the partial line
            with open(self.path, "r+b") as f:
                f.truncate(end)
        out = {}
        for line in raw[:end].splitlines():
            if line.strip():
                rec = json.loads(line)
                out[(rec["condition"], rec["front_end"], int(rec["seed"]))] = rec
        return out

    def reset(self) -> None:
        """Start an empty log."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "wb") as f:
            f.flush()
            os.fsync(f.fileno())

    def append(self, record: dict) -> None:
        """Durably append one record."""
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)


def assemble(records: Iterable[dict], conditions: Sequence[str], front_ends: Sequence[str],
             reuse: dict[tuple[str, str], str], summarize: Callable[[list[dict]], dict]) -> dict[str, dict]:
    """``pairs["<condition>|<front-end>"]``: summary + ``episodes`` (by seed); reused pairs copy their source."""
    by_pair: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        by_pair.setdefault((r["condition"], r["front_end"]), []).append(r)
    pairs: dict[str, dict] = {}
    for c in conditions:
        for fe in front_ends:
            src = reuse.get((c, fe))
            eps = sorted(by_pair.get((src or c, fe), []), key=lambda e: e["seed"])
            if not eps:
                continue
            if src is not None:
                eps = [{**e, "condition": c, "reused_from": src} for e in eps]
            pairs[f"{c}|{fe}"] = {"condition": c, "front_end": fe, "reused_from": src, **summarize(eps), "episodes": eps}
    return pairs
