"""The region front-ends, registered as catalogue variants: ``--plugins uno_gym.region_front_ends`` (or import it).

They need the key ``local`` of ``calibration_loop.json`` (``uno-gym calibrate local``), which the shipped weights do
not carry yet, so they are variants beside the paper's UNO, UNO++ and ``uno++-gdc`` rather than built-ins: each is its
base with the local calibration (``catalog.CALIBRATIONS["local"]``; the maths in ``uno_gym.region``).
"""

from __future__ import annotations

from uno_gym.plugins import register_variant

REGION_FRONT_ENDS: dict[str, str] = {
    "uno-region": "uno",
    "uno++-region": "uno++",
    "region-switch": "delta-switch",
}
"""Name -> base: Noisy-Or per pixel with local δ (without and with the SSMA leak), and the per-pixel switch by the
same local δ (the comparator that picks one expert per region where the others fuse)."""



def register() -> None:
    """Register every region front-end (again: a registry scope may have dropped them)."""
    for name, base in REGION_FRONT_ENDS.items():
        register_variant(name, base=base, calibration="local")


register()
