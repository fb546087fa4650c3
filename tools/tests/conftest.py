"""The models here are tiny: one thread is faster than two contending with a build on the same cores."""

import torch

torch.set_num_threads(1)
