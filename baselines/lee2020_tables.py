"""The paper's tables as experiments (``hazebench experiment table3|table4|table5``): which of
the baselines fills each row, how each is trained, and what each table reports.

The experiment runner (:mod:`hazebench.experiments`) reads :data:`EXPERIMENTS` and names no
model itself. Each table names the published numbers it is set beside (``reported``: a file of
``protocols/reported/``) and, for every row, ``label`` (the row of that file), ``model`` (the
registered model that scores it) and ``task`` (how to build its training task from the
experiment's options; None: no training).

- ``table3``: Table III's ablation of the joint network: the baseline without decoder D (so
  without depth and consistency losses), with decoder D but no consistency loss, and the whole
  network.
- ``table4``: Table IV's dehazing comparison, all five of its rows: DCP (no training), MSCNN,
  AOD-Net, DCPDN (its small variant with ``--variant small``) and the joint network, each CNN
  trained here on the same data, as the paper's were.
- ``table5``: Table V's depth comparison: the RGB-only regressor (Ma and Karaman's ResNet-50
  with up-projection, as the paper's; ResNet-18 with the small variant) and the joint network,
  each trained here.

The module is registered in the entry-point group ``hazebench.experiments``; the runner reads
its :data:`EXPERIMENTS`, the experiment's own options (:data:`OPTIONS`, shown by ``hazebench
experiment`` beside the training loop's) and how the real frames are hazed and scored
(:data:`REAL_FRAMES`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from hazebench.contract import TaskOption

__all__ = ["EXPERIMENTS", "Entry", "OPTIONS", "PAPER_OPTIONS", "REAL_FRAMES", "RGBDEPTH_ENCODERS"]


@dataclasses.dataclass(frozen=True)
class Entry:
    """One row of a table: ``label`` (the paper's row, as in protocols/reported/lee2020.toml),
    the registered model that scores it, and how to build its training task (None: no
    training)."""

    label: str
    model: str
    task: Callable[[dict[str, Any]], Any] | None


def _joint(**kw):
    def make(opts):
        from hazebench.baselines.joint.losses import LossWeights
        from hazebench.baselines.joint.model import JointTask

        weights = LossWeights(consistency=0.0) if kw.get("no_consistency") else LossWeights()
        return JointTask(opts.get("variant", "paper"), weights, opts.get("encoder_weights"),
                         depth_decoder=kw.get("depth_decoder", True), depth_term=opts.get("depth_term", "metres"))
    return make


def _mscnn(opts):
    from hazebench.baselines.mscnn import MSCNNTask

    return MSCNNTask()


def _dcpdn(opts):
    from hazebench.baselines.dcpdn import DCPDNTask

    return DCPDNTask(opts.get("variant", "paper"))


def _aodnet(opts):
    from hazebench.baselines.aodnet import AODNetTask

    return AODNetTask()


# the RGB-only regressor's encoder per experiment variant: the paper's (Ma and Karaman's
# ResNet-50), or ResNet-18 for the small variant (about 9x fewer step seconds on a CPU at 64 x 96)
RGBDEPTH_ENCODERS = {"paper": "resnet50", "small": "resnet18"}


def _rgbdepth(opts):
    from hazebench.baselines.rgbdepth import RGBDepthTask

    return RGBDepthTask(RGBDEPTH_ENCODERS[opts.get("variant", "paper")], "upproj", opts.get("rgbdepth_encoder_weights"))


# the tables' options, as every entry's task reads them (``opts``): shown by ``hazebench experiment``
OPTIONS = (
    TaskOption("variant", "paper", "The networks' sizes: the joint network's and DCPDN's, and the RGB-only regressor's "
               "encoder (paper: ResNet-50; small: ResNet-18).", choices=("paper", "small")),
    TaskOption("encoder_weights", None, "torchvision densenet201 weights for the joint network's encoder.", path=True),
    TaskOption("rgbdepth_encoder_weights", None, "torchvision resnet50 weights for the RGB-only regressor (table5).",
               path=True),
    # hazebench.baselines.joint.losses.DEPTH_TERMS, spelt out: importing the losses imports torch
    TaskOption("depth_term", "metres", "The joint network's depth loss: metres^2 (the paper's) or each image's depth "
               "over its deepest pixel (commensurate with the image terms).", choices=("metres", "scene-max")),
)

# what ``hazebench experiment --paper`` fixes among OPTIONS (besides the paper's schedule and size)
PAPER_OPTIONS = {"variant": "paper"}

# the real NYU frames every trained row is also scored on: the built-in protocol ``base`` (every
# frame of a folder as test data, under this paper's haze), renamed ``name``, with ``draws`` haze
# draws per frame and the experiment's data's input and scoring sizes; ``haze`` says whose haze
# that is, in the table's text
REAL_FRAMES = {"base": "folder", "name": "real-nyu", "draws": 8, "haze": "lee2020"}

EXPERIMENTS: dict[str, dict[str, Any]] = {
    "table3": {
        "title": "Table III: ablation of the joint network",
        "reported": "lee2020",  # protocols/reported/lee2020.toml
        "reported_on": "NYU-Depth V2, Lee et al. 2020",
        # the airlight error beside the paper's three: the first suspect of an ablation that
        # does not reproduce (a head that learned nothing caps the reconstruction's SSIM)
        "metrics": ("ssim_dehazed", "ssim_transmission", "depth_rmse", "airlight_abs_error"),
        "select": "val_ssim_dehazed",
        "entries": (Entry("joint-baseline", "joint", _joint(depth_decoder=False)),
                    Entry("joint-no-consistency", "joint", _joint(no_consistency=True)),
                    Entry("joint", "joint", _joint())),
    },
    "table4": {
        "title": "Table IV: dehazing",
        "reported": "lee2020",  # protocols/reported/lee2020.toml
        "reported_on": "NYU-Depth V2, Lee et al. 2020",
        "metrics": ("ssim_dehazed", "ssim_transmission"),
        "select": "val_ssim_dehazed",
        "entries": (Entry("dcp", "dcp", None), Entry("mscnn", "mscnn", _mscnn), Entry("aodnet", "aodnet", _aodnet),
                    Entry("dcpdn", "dcpdn", _dcpdn), Entry("joint", "joint", _joint())),
    },
    "table5": {
        "title": "Table V: depth",
        "reported": "lee2020",  # protocols/reported/lee2020.toml
        "reported_on": "NYU-Depth V2, Lee et al. 2020",
        "metrics": ("depth_rmse", "depth_rel", "depth_delta1", "depth_delta2", "depth_delta3"),
        "select": "val_depth_rmse",
        "entries": (Entry("rgbdepth", "rgbdepth", _rgbdepth), Entry("joint", "joint", _joint())),
    },
}
