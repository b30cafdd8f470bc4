"""Development look (validation frames only, pre-retraining weights): the region link's k by calibrate local's rule."""
import json
import shutil
import sys
from pathlib import Path

from uno_gym import catalog
from uno_gym.agents.calibrate.local import LINK_KEY, choose_link
from uno_gym.perception import loop_calibration
from uno_gym.perception.loop_calibration import _parse

src, dst = Path("runs/dev/weights/drive-ic"), Path("runs/dev/weights/drive-link")
if dst.exists():
    shutil.rmtree(dst)
shutil.copytree(src, dst)
raw = loop_calibration.read(dst)
stats = _parse(catalog.CALIBRATIONS["local"].reads, raw["local"])
power, selection = choose_link(dst, Path("data/drive"), stats)
raw_local = raw["local"]
raw_local["link_selection"] = selection
loop_calibration.update(dst, {"local": raw_local, LINK_KEY: power}, command=" ".join(sys.argv))
print("chosen k", power)
for k, row in selection["summary"].items():
    print(f"  k {k}: in distribution {row['in_distribution']:.2f}, validation grid {row['validation_grid']:.2f}")
json.dump(selection, open("runs/dev/link/link_selection_drive.json", "w"), indent=1)
