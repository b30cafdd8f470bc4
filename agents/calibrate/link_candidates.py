"""Plugin: the candidate link powers of ``uno-gym calibrate link`` as front-ends ``uno++-gd-k<k>``, ``uno++-gdc-k<k>``.

Imported (``load_plugins``) by ``choose-link`` and by each of its study workers; importing it registers the
candidates, so nothing else imports it.
"""

from __future__ import annotations

from uno_gym import catalog, plugins
from uno_gym.agents.calibrate.choose_link import CANDIDATES, candidate_name


class Candidate:
    """``factory(env_family)`` of one candidate: a shipped front-end with its k overridden."""

    def __init__(self, front_end: str, k: float) -> None:
        self.front_end, self.k = front_end, float(k)

    def __call__(self, env_family: str):
        from uno_gym.perception.loader import load_front_end

        return load_front_end(self.front_end, env_family, link_power=self.k)


def _prefixes() -> dict[str, str]:
    """Factory attribute prefix (the link type's ``candidates``) -> the front-end whose candidates it builds, longest
    prefix first."""
    pairs = {kind.candidates: name for name, kind in catalog.chosen_links().items()}
    return dict(sorted(pairs.items(), key=lambda p: -len(p[0])))


def __getattr__(attr: str):
    """``candidate_<k>`` / ``consistency_candidate_<k>`` / ... factories, so a ``"module:attr"`` string rebuilds each
    candidate in any process."""
    if not attr.startswith("__"):
        for prefix, front_end in _prefixes().items():
            if attr.startswith(prefix):
                try:
                    return Candidate(front_end, float(attr[len(prefix):]))
                except ValueError:
                    break
    raise AttributeError(attr)


for _prefix, _fe in _prefixes().items():
    for _k in CANDIDATES:
        plugins.register_front_end(candidate_name(_k, _fe), f"{__name__}:{_prefix}{_k:g}")
