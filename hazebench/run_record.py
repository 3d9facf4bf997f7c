"""The questions asked of a run record (``run.json``, as :func:`hazebench.results.run_record`
writes it), answered in one place for the harness, the CLI, leaderboards, pictures and
comparisons alike.

A record is the JSON dict itself (it is read back by old and new versions alike); these
functions know which keys say what, including what records written before a key existed mean.
"""

from __future__ import annotations

from typing import Any

__all__ = ["flavour", "protocol_flavour", "in_own_flavour", "scored_pairs", "scored_on", "open_scored"]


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
