"""Identification of the AX-12 model from recordings, with honest fit quality.

* :func:`identify_step`: A and B from a constant-voltage step (the paper's
  Fig. 3), by the paper's method and by least squares with 95 % intervals.
* :func:`identify_pd`: kp and kd of the internal controller from a
  closed-loop step (Fig. 4), by re-simulating the sampled-data loop, with
  profile intervals and an identifiability verdict per gain.
"""

from ax12lab.identify.checks import IdentifyError
from ax12lab.identify.pd import PDModelFit, PDResult, identify_pd, simulate_batch
from ax12lab.identify.stats import fit_percent
from ax12lab.identify.step import PaperStep, StepResult, identify_step, paper_method

__all__ = [
    "IdentifyError",
    "PDModelFit",
    "PDResult",
    "PaperStep",
    "StepResult",
    "fit_percent",
    "identify_pd",
    "identify_step",
    "paper_method",
    "simulate_batch",
]
