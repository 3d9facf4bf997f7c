"""``hazy``: the hazy input returned as the dehazed image, the floor every method must beat."""

from __future__ import annotations

import numpy as np

from hazebench.models import Model, Prediction


class Hazy(Model):
    """Identity: predicts ``dehazed = hazy``."""

    name = "hazy"
    outputs = ("dehazed",)

    def predict(self, hazy: np.ndarray) -> Prediction:
        return Prediction(dehazed=hazy)
