"""Plugin: the candidate relative link powers of ``uno-gym choose-link`` as front-ends ``uno++-gd-k<k>``.

Imported (``load_plugins``) by ``choose-link`` and by each of its study workers; importing it registers the
candidates, so nothing else imports it.
"""

from __future__ import annotations

from uno_gym import plugins

from .choose_link import CANDIDATES, FRONT_END, candidate_name


class Candidate:
    """``factory(env_family)`` of one candidate: the shipped ``uno++-gd`` with its k overridden."""

    def __init__(self, k: float) -> None:
        self.k = float(k)

    def __call__(self, env_family: str):
        from uno_gym.perception.loader import load_front_end

        return load_front_end(FRONT_END, env_family, link_power=self.k)


def __getattr__(attr: str):
    """``candidate_<k>`` factories, so a ``"module:attr"`` string rebuilds each candidate in any process."""
    if attr.startswith("candidate_"):
        return Candidate(float(attr[len("candidate_"):]))
    raise AttributeError(attr)


for _k in CANDIDATES:
    plugins.register_front_end(candidate_name(_k), f"{__name__}:candidate_{_k:g}")
