"""Does the new 120-scene validation split call for refitting the shipped deviation-ratio statistics?

Fits the statistics (mean, std of each expert's per-image metric) on the new validation split with the shipped
networks, beside the shipped ones (fitted on the earlier 8 / 14-scene split), and reports the shipped statistics'
mean deviation ratio on the new split's frames (about 1 when the shipped calibration still describes clean data).
Run from the repository root after collecting data/<env>/val:

    python docs/results/perception/legacy/check_calibration.py > docs/results/perception/legacy/calibration_check.json
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from uno_gym.perception.dataset import load_split
from uno_gym.perception.loader import EXPERT_INPUTS
from uno_gym.perception.weights import load_models, shipped_dir
from uno_gym.preprocess import depth_to_tensor, rgb_to_tensor
from uno_gym.uncertainty import CalibrationStats
from uno_gym.uno import UNOFusion, fit_calibration

ENVS = {"uno_gym/Drive-v0": "data/drive", "uno_gym/Navigate-v0": "data/navigate"}
METRICS = ("temperature", "entropy")
"""δ = min(Ave.Temp, Ave.En): the paper's UNO metrics."""


def check(env_id: str, data: str) -> dict:
    torch.set_num_threads(1)
    weights = Path(shipped_dir(env_id))
    models, manifest = load_models(weights)
    n = len(manifest["class_names"])
    shipped = CalibrationStats.load(weights / "calibration.json", experts=list(EXPERT_INPUTS), num_classes=n)
    uno = UNOFusion({k: models[k] for k in EXPERT_INPUTS}, EXPERT_INPUTS, metrics=METRICS,
                    tempnets={"rgb": models["tempnet_rgb"], "depth": models["tempnet_depth"]}).eval()
    val, meta = load_split(data, "val")
    batches = [(rgb_to_tensor(val["rgb"][i:i + 60]), depth_to_tensor(val["depth"][i:i + 60], meta.max_depth))
               for i in range(0, len(val["fog"]), 60)]
    refit = fit_calibration(uno, batches, num_classes=n)
    out: dict = {"env_id": env_id, "val_frames": int(len(val["fog"])), "val_scenes": int(len(np.unique(val["scene"]))),
                 "experts": {}}
    uno.stats = shipped
    with torch.no_grad():
        deltas = [uno(rgb, depth)[1] for rgb, depth in batches]
    for e in EXPERT_INPUTS:
        out["experts"][e] = {m: {"shipped": dict(zip(("mean", "std"), map(float, shipped.get(e, m)), strict=True)),
                                 "new_val": dict(zip(("mean", "std"), map(float, refit.get(e, m)), strict=True))}
                             for m in METRICS}
        d = torch.cat([x[e] for x in deltas]).double()
        out["experts"][e]["shipped_delta_on_new_val"] = {"mean": float(d.mean()), "share_below_0.9": float((d < 0.9).double().mean())}
    return out


if __name__ == "__main__":
    print(json.dumps([check(e, d) for e, d in ENVS.items()], indent=2))
