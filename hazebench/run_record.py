"""The questions asked of a run record (``run.json``, as :func:`hazebench.results.run_record`
writes it), answered in one place for the harness, the CLI, leaderboards, pictures and
comparisons alike.

A record is the JSON dict itself (it is read back by old and new versions alike); these
functions know which keys say what, including what records written before a key existed mean.
:class:`RunRecord` is the same knowledge as one typed view: the facts leaderboards, pictures
and comparisons read, named once.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["RunRecord", "flavour", "protocol_flavour", "in_own_flavour", "scored_pairs", "scored_on", "open_scored"]


def protocol_flavour(rec: dict[str, Any]) -> str:
    """The image-metric flavour the record's protocol scores in (its ``ssim_flavour``)."""
    return rec["protocol"]["scoring"]["ssim_flavour"]


def flavour(rec: dict[str, Any]) -> str:
    """The image-metric flavour a run (or a job's part) was scored in; the protocol's own for
    records written before ``evaluate --flavour``."""
    return rec.get("flavour") or protocol_flavour(rec)


def in_own_flavour(rec: dict[str, Any]) -> bool:
    """Whether the run was scored in its protocol's own flavour (a leaderboard row's
    ``flavour`` is then "", as on boards written before ``evaluate --flavour``)."""
    return flavour(rec) == protocol_flavour(rec)


def scored_pairs(rec: dict[str, Any]) -> bool:
    """Whether the run scored a published set of pairs (``evaluate --layout``: SOTS, O-HAZE,
    ...), which has no haze parameters, rather than a generated dataset."""
    return "layout" in rec["dataset"]


def scored_on(rec: dict[str, Any]) -> str:
    """What a run scored, in words: the protocol and split, or the published set."""
    d, p = rec["dataset"], rec["protocol"]
    if scored_pairs(rec):
        return f"{d['set']} ({d['layout']} layout, protocol {p['name']} v{p['version']})"
    return f"{p['name']} v{p['version']} / {d['split']}"


def open_scored(rec: dict[str, Any], *, check_pixels: bool = True):
    """The data a run scored, opened where the record says it was: its published pairs
    (:func:`hazebench.pairs.open_pairs`) or its generated dataset
    (:func:`hazebench.dataset.open_dataset`).

    Raises
    ------
    ValueError
        The data's fingerprint is no longer the one the run scored (what is drawn or compared
        from it would not match the scores); DatasetError and the pair set's errors as their
        openers raise them.
    """
    d = rec["dataset"]
    if scored_pairs(rec):
        from hazebench.pairs import open_pairs

        data = open_pairs(d["path"], d["layout"], name=d["set"])
    else:
        from hazebench.dataset import open_dataset

        data = open_dataset(d["path"], check_pixels=check_pixels)
    if data.fingerprint != d["fingerprint"]:
        raise ValueError(f"{d['path']} is no longer the data the results were scored on (its fingerprint changed): "
                         "what is drawn from it would not match the scores")
    return data


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """A run record (``run.json``) read through one typed view: what ran (model, weights,
    parameters), on what (protocol, data, split, tuples) and how it was scored (flavour, depth
    options), and its aggregates. ``json`` is the record itself."""

    json: dict[str, Any]

    @property
    def model_name(self) -> str:
        return self.json["model"]["name"]

    @property
    def model_spec(self) -> str:
        return self.json["model"]["spec"]

    @property
    def model_params(self) -> dict[str, Any]:
        """The model's parameters (``--set``); {} for none."""
        return dict(self.json["model"].get("params") or {})

    @property
    def weights(self) -> dict[str, Any]:
        """``{"path", "sha256", "name"}`` of the weights (all None for none)."""
        return self.json["model"]["weights"]

    @property
    def weights_name(self) -> str | None:
        """What a leaderboard shows for the weights: the shipped file's place, or the path."""
        return self.weights.get("name", self.weights["path"])

    @property
    def depth_scaling(self) -> str | list[str] | None:
        """How the run's depth was aligned: one rule, the rules of its tuples, or None."""
        return self.json["model"]["depth_scaling"]

    @property
    def protocol(self) -> dict[str, Any]:
        """The protocol as recorded (``Protocol.as_dict()``)."""
        return self.json["protocol"]

    @property
    def dataset(self) -> dict[str, Any]:
        return self.json["dataset"]

    @property
    def split(self) -> str:
        return self.dataset["split"]

    @property
    def tuples_scored(self) -> int:
        return self.dataset["tuples_scored"]

    @property
    def scored_fingerprint(self) -> str:
        """The fingerprint of the tuples scored (all of a split, or the first ``--limit``)."""
        return self.dataset["scored_fingerprint"]

    @property
    def depth_options(self):
        """The depth alignment, crop and cap (:class:`hazebench.depth_options.DepthOptions`)."""
        from hazebench.depth_options import DepthOptions

        return DepthOptions.from_dict(self.json.get("depth_scoring"))

    @property
    def aggregates(self) -> dict[str, dict[str, float]]:
        """Metric -> ``{"mean", "ci_low", "ci_high", "n"}``."""
        return self.json["aggregates"]

    @property
    def flavour(self) -> str:
        return flavour(self.json)

    @property
    def in_own_flavour(self) -> bool:
        return in_own_flavour(self.json)

    @property
    def scored_pairs(self) -> bool:
        return scored_pairs(self.json)

    @property
    def scored_on(self) -> str:
        return scored_on(self.json)

    @property
    def data_set(self) -> str:
        """Published pairs: which set, in which layout, how many pairs; a dataset: ``""``."""
        d = self.dataset
        return f"{d['set']} ({d['layout']} layout, {d['pairs']} pairs)" if self.scored_pairs else ""

    def open_scored(self, *, check_pixels: bool = True):
        """:func:`open_scored` of this record."""
        return open_scored(self.json, check_pixels=check_pixels)
