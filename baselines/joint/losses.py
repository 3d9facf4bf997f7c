"""The training loss of Lee et al. 2020 (Eq. 4-7), with every term's weight configurable.

.. math:: E = E_R + E_\\alpha + E_t + E_D + \\lambda E_C

Choices the paper leaves open:

- every ``||.||^2`` is the mean squared error over the elements (pixels and channels), so the
  terms are comparable whatever the image size; the depth term only over pixels with a
  measured depth (> 0);
- the rehazing term rebuilds I_recon = J t + A (1 - t) from the predicted t and A and, by
  default, the **ground-truth** clear image: Sec. III-B reconstructs the hazy image "using the
  predicted transmission map, atmospheric light, and the original image", two sentences after
  calling the ground truth the "original clean image J". ``rehaze_from="direct"`` uses the
  network's J_direct instead (hazebench's earlier reading: it also trains the J decoder). With
  J_recon it would be identically the input wherever t >= t_min (J_recon inverts Eq. 1
  exactly), a term that teaches nothing, so that is not offered;
- E_C is the square of the per-image standard deviation (population) of
  C = ln(t) / D over all pixels, averaged over the batch; ln t is guarded by clamping t to
  [1e-6, 1] (D is positive by construction, >= 1e-3 m);
- lambda defaults to 1 ("set empirically" in the paper; with depth in metres and beta / max d
  of order 0.1 to 1, C's variance is of order 0.01 to 0.1, comparable to the other terms).

The ablations of Table III: without decoder D, a network built with ``depth_decoder=False``
(no depth, so neither E_D nor E_C); without the consistency loss, ``consistency = 0``.
"""

from __future__ import annotations

import dataclasses

import torch

__all__ = ["LossWeights", "joint_loss", "consistency_loss", "REHAZE_FROM", "DEPTH_TERMS"]

REHAZE_FROM = ("clear", "direct")  # the J of the rehazing term: the ground truth (the paper's), or J_direct
# the depth term's units: metres (the paper's ||D_pred - D||^2, of order 1 m^2 at the start
# against 0.01 for the image terms, so it dominates the gradient into the shared encoder), or
# each image's depth over its deepest measured pixel ("scene-max", of order 0.01-0.1 like them)
DEPTH_TERMS = ("metres", "scene-max")


@dataclasses.dataclass(frozen=True)
class LossWeights:
    dehaze_recon: float = 1.0   # ||J_recon - J||^2
    dehaze_direct: float = 1.0  # ||J_direct - J||^2
    rehaze: float = 1.0         # ||I_recon - I||^2
    airlight: float = 1.0       # ||A_pred - A||^2
    transmission: float = 1.0   # ||t_pred - t||^2
    depth: float = 1.0          # ||D_pred - D||^2
    consistency: float = 1.0    # lambda, on ||std(ln t_pred / D_pred)||^2

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def consistency_loss(t: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """mean over the batch of std(ln t / D)^2, the std over each image's pixels (Eq. 7)."""
    c = torch.log(t.clamp(1e-6, 1.0)) / depth
    c = c.flatten(1)
    return c.var(dim=1, unbiased=False).mean()


def joint_loss(out, batch: dict, weights: LossWeights = LossWeights(), *,
               rehaze_from: str = "clear", depth_term: str = "metres") -> dict[str, torch.Tensor]:
    """All terms and their weighted sum ``total``.

    ``out`` is a :class:`~hazebench.baselines.joint.network.JointOutput`; ``batch`` holds
    ``hazy``, ``clear`` (N x 3 x H x W), ``transmission``, ``depth`` (N x 1 x H x W) and
    ``airlight`` (N x 3). ``rehaze_from``: the J of the rehazing term (``REHAZE_FROM``).
    ``depth_term``: ``"metres"`` (the paper's) or ``"scene-max"``, the MSE of both depths
    divided by each image's deepest measured ground-truth depth (``DEPTH_TERMS``); the
    consistency term keeps metres either way (a scale of D moves C's variance by its square).
    """
    if rehaze_from not in REHAZE_FROM:
        raise ValueError(f"rehaze_from must be one of {', '.join(REHAZE_FROM)}, got {rehaze_from!r}")
    if depth_term not in DEPTH_TERMS:
        raise ValueError(f"depth_term must be one of {', '.join(DEPTH_TERMS)}, got {depth_term!r}")
    mse = torch.nn.functional.mse_loss
    hazy, clear = batch["hazy"], batch["clear"]
    a = out.airlight[:, :, None, None]
    j = clear if rehaze_from == "clear" else out.j_direct
    i_recon = j * out.transmission + a * (1 - out.transmission)
    terms = {
        "dehaze_recon": mse(out.j_recon, clear),
        "dehaze_direct": mse(out.j_direct, clear),
        "rehaze": mse(i_recon, hazy),
        "airlight": mse(out.airlight, batch["airlight"]),
        # a per-channel transmission (per-channel beta): the one predicted plane against each of its planes
        "transmission": mse(out.transmission.expand_as(batch["transmission"]), batch["transmission"]),
    }
    if out.depth is not None:
        known = batch["depth"] > 0  # 0 = no measurement: not a depth to learn
        pred, gt = out.depth, batch["depth"]
        if depth_term == "scene-max":  # per image, over its deepest measured pixel (>= 1e-6 m)
            scale = gt.flatten(1).amax(dim=1).clamp_min(1e-6)[:, None, None, None]
            pred, gt = pred / scale, gt / scale
        terms["depth"] = mse(pred[known], gt[known]) if known.any() else out.depth.sum() * 0
        terms["consistency"] = consistency_loss(out.transmission, out.depth)
    else:  # the ablation without decoder D
        zero = out.transmission.sum() * 0
        terms["depth"], terms["consistency"] = zero, zero
    w = dataclasses.asdict(weights)
    terms["total"] = sum(w[k] * v for k, v in terms.items())
    return terms
