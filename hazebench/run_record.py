"""The questions asked of a run record (``run.json``, as :func:`hazebench.results.run_record`
writes it), answered in one place for the harness, the CLI, leaderboards, pictures and
comparisons alike.

A record is the JSON dict itself (it is read back by old and new versions alike); these
functions know which keys say what, including what records written before a key existed mean.
"""

from __future__ import annotations

from typing import Any

__all__ = ["flavour", "protocol_flavour", "in_own_flavour", "scored_pairs", "scored_on"]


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
