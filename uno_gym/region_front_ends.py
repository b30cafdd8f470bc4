"""The region front-ends, registered as catalogue variants: ``--plugins uno_gym.region_front_ends`` (or import it).

They need the key ``local`` of ``calibration_loop.json`` (``uno-gym calibrate local``), which the shipped weights do
not carry yet, so they are variants beside the paper's UNO, UNO++ and ``uno++-gdc`` rather than built-ins: each is its
base with the local calibration (``catalog.CALIBRATIONS["local"]``; the maths in ``uno_gym.region``).
"""

from __future__ import annotations

from uno_gym.plugins import register_variant

REGION_FRONT_ENDS: dict[str, tuple[str, str]] = {
    "uno-region": ("uno", "local"),
    "uno++-region": ("uno++", "local"),
    "region-switch": ("delta-switch", "local"),
    "uno++-region-ic": ("uno++", "local-ic"),
    "region-switch-ic": ("delta-switch", "local-ic"),
    "uno++-region-link": ("uno++", "local-ic-link"),
}
"""Name -> (base, calibration): Noisy-Or per pixel with local δ (without and with the SSMA leak), and the per-pixel
switch by the same local δ (the comparator that picks one expert per region where the others fuse); the ``-ic`` pair
adds each sensor image's contrast to the local metrics (``catalog.CALIBRATIONS["local-ic"]``), which sees a stuck
sensor that the expert's own uncertainty does not; ``uno++-region-link`` is ``uno++-region-ic`` with a relative link
per pixel, its k chosen on validation frames (``catalog.CALIBRATIONS["local-ic-link"]``): between fusing everywhere
and switching per pixel, where the data puts it."""



def register() -> None:
    """Register every region front-end (again: a registry scope may have dropped them)."""
    for name, (base, calibration) in REGION_FRONT_ENDS.items():
        register_variant(name, base=base, calibration=calibration)


register()
