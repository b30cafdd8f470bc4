"""A ``--plugins`` module that turns torch's oneDNN kernels off in every process that imports it (the study's
workers too): the plain kernels a machine without oneDNN (e.g. ARM) takes. Used by ``episode_agreement.py``."""

import torch

torch.backends.mkldnn.enabled = False
