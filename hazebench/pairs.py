"""Published hazy / clear pairs as evaluation data: ``hazebench evaluate --data DIR --layout NAME``.

The standard dehazing sets are folders of pairs, each with its own naming. :func:`open_pairs`
matches a folder's hazy images to their ground truth by one of these layouts, and gives the
harness what a generated dataset gives it (a split of samples, a fingerprint, the protocol
``pairs``: each hazy image given to the model at its own size and the output scored against
its ground truth at that size). Only the dehazing metrics apply: published pairs have no
depth, transmission or airlight. Images that match nothing are listed (on the command line, and
in the run record), never silently dropped.

Layouts (the folder names are matched case-insensitively):

- ``sots``: RESIDE SOTS indoor and outdoor (Li et al., "Benchmarking single-image dehazing and
  beyond", IEEE TIP 2019): ``hazy/ID_k.png`` (indoor, k = 1..10) or ``hazy/ID_A_beta.jpg``
  (outdoor, airlight and beta in the name) to ``gt/ID.png`` (or ``clear/``, ``GT/``). Where a
  ground truth is larger than its hazy image (SOTS outdoor's are), it is centre-cropped to the
  hazy image's size, as FFA-Net's RESIDE loader does (zhilin007/FFA-Net, ``net/data_utils.py``:
  ``tfs.CenterCrop(haze.size[::-1])(clear)``), which DehazeFormer and most SOTS numbers since
  inherit: top = ``int(round((H - h) / 2))``, left likewise (torchvision's rounding).
- ``hsts``: RESIDE HSTS's synthetic part, ``synthetic/`` (or ``hazy/``) to ``original/`` (or
  ``gt/``), the same file stem.
- ``ntire``: the NTIRE challenge sets O-HAZE, I-HAZE, NH-HAZE and Dense-Haze (Ancuti et al.),
  ``NN_outdoor_hazy.jpg`` to ``NN_outdoor_GT.jpg`` (O-HAZE), ``NN_indoor_hazy`` to
  ``NN_indoor_GT`` (I-HAZE), ``NN_hazy.png`` to ``NN_GT.png`` (NH-HAZE, Dense-Haze), in one
  folder or in ``hazy/`` and ``GT/`` subfolders (``o-haze``, ``i-haze``, ``nh-haze`` and
  ``dense-haze`` name the same layout).
- ``same-name``: ``hazy/NAME`` to ``GT/NAME`` (or ``gt/``, ``clear/``), the same file stem, as
  DehazeFormer's data folders are laid out.

Outside ``sots``, a pair whose two images differ in size is refused, naming it.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hazebench import _io, store
from hazebench.manifest import pairs_row
from hazebench.names import check_name, slug
from hazebench.protocol import Protocol, load_protocol

__all__ = ["LAYOUTS", "PairsError", "PairSet", "open_pairs", "match_pairs", "Pair"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
# a layout's name (and its aliases) -> the canonical one
LAYOUTS = {"sots": "sots", "hsts": "hsts", "ntire": "ntire", "o-haze": "ntire", "i-haze": "ntire",
           "nh-haze": "ntire", "dense-haze": "ntire", "same-name": "same-name"}
_GT_DIRS = ("gt", "clear", "groundtruth", "ground_truth")
_NTIRE = re.compile(r"(?P<id>\d+)_(?:(?P<scene>indoor|outdoor)_)?(?P<kind>hazy|gt)", re.IGNORECASE)
_SOTS = re.compile(r"(?P<id>[^_]+)_(?P<rest>.+)")


class PairsError(ValueError):
    """A folder that is not the layout it was said to be, or a pair that cannot be scored."""


@dataclasses.dataclass(frozen=True)
class Pair:
    """One hazy image and its ground truth. ``scene`` is the ground truth's id (the unit a
    bootstrap resamples: SOTS has ten hazy images of each scene)."""

    tuple_id: str
    scene: str
    hazy: Path
    clear: Path


@dataclasses.dataclass(frozen=True)
class Matched:
    pairs: list[Pair]
    unmatched: list[str]  # files (relative to the root) that belong to no pair, with why


def _images(folder: Path, root: Path, unmatched: list[str]) -> list[Path]:
    """The image files of ``folder``. A symbolic link is followed only to a file inside ``root``:
    one that leads nowhere (a loop, a missing target) or out of the folder is listed among the
    unmatched with why, never read and never dropped without a word."""
    out = []
    top = root.resolve()
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if p.is_symlink():
            try:
                target = p.resolve(strict=True)
            except (OSError, RuntimeError):  # a loop or a missing target
                unmatched.append(f"{p.relative_to(root)}: a symbolic link that leads nowhere (a loop or a missing "
                                 "file)")
                continue
            if not target.is_relative_to(top):
                unmatched.append(f"{p.relative_to(root)}: a symbolic link out of the folder: not followed")
                continue
        if p.is_file():
            out.append(p)
    return out


def _subdir(root: Path, names: Sequence[str]) -> Path | None:
    by_lower = {p.name.lower(): p for p in root.iterdir() if p.is_dir()}
    present = [by_lower[n] for n in names if n in by_lower]
    if len(present) > 1:
        raise PairsError(f"{root} holds both {present[0].name}/ and {present[1].name}/: which is meant is not clear; "
                         "keep one of them (or move the other away)")
    return present[0] if present else None


def _two_folders(root: Path, hazy_names, gt_names, layout: str) -> tuple[Path, Path]:
    hazy, gt = _subdir(root, hazy_names), _subdir(root, gt_names)
    if hazy is None or gt is None:
        want = f"{'/'.join(hazy_names)}/ and {'/'.join(gt_names)}/"
        raise PairsError(f"{root} is not a {layout!r} folder: it needs the subfolders {want}")
    return hazy, gt


def _by_stem(images: list[Path], root: Path, what: str, unmatched: list[str]) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for p in images:
        if p.stem in out:
            unmatched.append(f"{p.relative_to(root)}: a second {what} named {p.stem!r} (beside "
                             f"{out[p.stem].relative_to(root)})")
        else:
            out[p.stem] = p
    return out


def match_pairs(root: str | Path, layout: str) -> Matched:
    """The pairs of folder ``root`` under ``layout`` (see the module's description), sorted by
    tuple id, and every image that belongs to none."""
    root = Path(root)
    if not root.is_dir():
        raise PairsError(f"{root} is not a folder")
    if layout not in LAYOUTS:
        raise PairsError(f"unknown layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    kind = LAYOUTS[layout]
    pairs: list[Pair] = []
    unmatched: list[str] = []
    if kind == "ntire":
        sub = _subdir(root, ("hazy",)), _subdir(root, ("gt",))
        files = (_images(sub[0], root, unmatched) + _images(sub[1], root, unmatched)) if all(sub) \
            else _images(root, root, unmatched)
        found: dict[str, dict[str, Path]] = {}
        for p in files:
            m = _NTIRE.fullmatch(p.stem)
            if m is None:
                unmatched.append(f"{p.relative_to(root)}: not NN_hazy / NN_GT (or NN_outdoor_hazy, NN_indoor_GT)")
                continue
            key = f"{m['id']}_{m['scene'].lower()}" if m["scene"] else m["id"]
            side = found.setdefault(key, {})
            k = m["kind"].lower()
            if k in side:
                unmatched.append(f"{p.relative_to(root)}: a second {k} image of {key}")
            else:
                side[k] = p
        for key, side in sorted(found.items()):
            if "hazy" in side and "gt" in side:
                pairs.append(Pair(key, key, side["hazy"], side["gt"]))
            else:
                have, missing = ("hazy", "GT") if "hazy" in side else ("gt", "hazy")
                unmatched.append(f"{side[have].relative_to(root)}: no {missing} image of {key}")
        return Matched(pairs, unmatched)
    if kind == "hsts":
        hazy_dir, gt_dir = _two_folders(root, ("synthetic", "hazy"), ("original", *_GT_DIRS), layout)
    else:  # sots, same-name
        hazy_dir, gt_dir = _two_folders(root, ("hazy", "haze"), _GT_DIRS, layout)
    gts = _by_stem(_images(gt_dir, root, unmatched), root, "ground truth", unmatched)
    used = set()
    for p in _images(hazy_dir, root, unmatched):
        if kind == "sots":
            m = _SOTS.fullmatch(p.stem)
            scene = m["id"] if m else None
            if m is None:
                unmatched.append(f"{p.relative_to(root)}: not ID_k or ID_A_beta")
                continue
        else:
            scene = p.stem
        if scene not in gts:
            unmatched.append(f"{p.relative_to(root)}: no ground truth {scene}.* in {gt_dir.relative_to(root)}/")
            continue
        used.add(scene)
        pairs.append(Pair(p.stem, scene, p, gts[scene]))
    for scene, p in sorted(gts.items()):
        if scene not in used:
            unmatched.append(f"{p.relative_to(root)}: no hazy image of {scene}")
    ids = [q.tuple_id for q in pairs]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise PairsError(f"{root}: hazy images {dup[:5]} appear twice (different extensions?)")
    return Matched(sorted(pairs, key=lambda q: q.tuple_id), unmatched)


def centre_crop(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``img`` cut to ``size = (h, w)`` about its centre, torchvision's ``CenterCrop`` rounding
    (top = ``int(round((H - h) / 2))``, Python's round: half to even)."""
    h, w = size
    top, left = int(round((img.shape[0] - h) / 2.0)), int(round((img.shape[1] - w) / 2.0))
    return img[top:top + h, left:left + w]


class PairSet:
    """A folder of pairs, opened: what :func:`hazebench.harness.evaluate` needs of a dataset
    (``path``, ``protocol``, ``fingerprint``, ``format``, ``split("test")``), and the layout,
    the set's name and the unmatched images."""

    def __init__(self, root: Path, layout: str, matched: Matched, protocol: Protocol, name: str):
        self.path, self.layout, self.protocol, self.name = root, layout, protocol, name
        self.pairs, self.unmatched = matched.pairs, matched.unmatched
        self.format = "pairs"
        self.rows = self._rows()
        self.fingerprint = store.dataset_fingerprint(self.rows)

    @property
    def splits(self) -> list[str]:
        return ["test"]

    def _rows(self):
        """One row per pair, in the manifest's columns that the harness and fingerprint use; the
        checksums are of the pixels as decoded (and cropped), so a re-encoded file that decodes
        to the same pixels keeps the fingerprint."""
        import pandas as pd

        scenes = {s: k for k, s in enumerate(sorted({p.scene for p in self.pairs}))}
        draws: dict[str, int] = {}
        rows = []
        for p in self.pairs:
            hazy, clear = _read_pair(p, self.layout)
            draw = draws.get(p.scene, 0)
            draws[p.scene] = draw + 1
            rows.append(pairs_row({
                "tuple_id": p.tuple_id, "split": "test", "frame": scenes[p.scene], "frame_name": p.scene,
                "draw": draw, "airlight_r": float("nan"), "airlight_g": float("nan"), "airlight_b": float("nan"),
                "beta": float("nan"), "hazy_sha256": _io.sha256_array(hazy), "clear_sha256": _io.sha256_array(clear),
                "depth_sha256": "", "file": str(p.hazy.relative_to(self.path)),
                "clear_file": str(p.clear.relative_to(self.path)), "height": hazy.shape[0], "width": hazy.shape[1]}))
        return pd.DataFrame(rows, columns=None if rows else ["tuple_id", "split", "frame", "draw", "hazy_sha256"])

    def split(self, name: str = "test", *, size=None, shared_frames: bool = False):
        """The pairs, as :meth:`hazebench.dataset.HazyDataset.split` (``shared_frames``: no
        effect, each pair's images are its own)."""
        if name != "test":
            raise PairsError(f"{self.path}: a folder of pairs has one split, 'test'; got {name!r}")
        if size is not None:
            raise PairsError("pairs are scored at their own sizes")
        return PairView(self)

    def __getitem__(self, name: str):
        return self.split(name)

    def describe(self) -> dict:
        """What a run record says of the data beyond a dataset's entries."""
        return {"set": self.name, "layout": self.layout, "pairs": len(self.pairs), "unmatched": list(self.unmatched)}

    def __repr__(self) -> str:
        return (f"<PairSet {self.name} ({self.layout}) at {self.path}: {len(self.pairs)} pairs, "
                f"{len(self.unmatched)} unmatched>")


def _read_pair(p: Pair, layout: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        hazy, clear = _io.read_rgb(p.hazy), _io.read_rgb(p.clear)
    except _io.ImageError as exc:
        raise PairsError(str(exc)) from None
    if hazy.shape != clear.shape:
        if LAYOUTS[layout] == "sots" and clear.shape[0] >= hazy.shape[0] and clear.shape[1] >= hazy.shape[1]:
            clear = centre_crop(clear, hazy.shape[:2])
        else:
            raise PairsError(f"pair {p.tuple_id}: {p.hazy.name} is {hazy.shape[1]} x {hazy.shape[0]} but "
                             f"{p.clear.name} is {clear.shape[1]} x {clear.shape[0]}: a pair must be one size")
    return hazy, clear


class PairView(Sequence):
    """The pairs as samples (:class:`hazebench.dataset.Sample` with ``depth``,
    ``transmission``, ``airlight`` and ``beta`` None), each checked against its checksum."""

    def __init__(self, ps: PairSet):
        self.ps, self.rows, self.name = ps, ps.rows, "test"

    def __len__(self) -> int:
        return len(self.ps.pairs)

    def __getitem__(self, i):
        from hazebench.dataset import Sample

        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if not -len(self) <= i < len(self):
            raise IndexError(f"{len(self)} pairs, index {i} is out of range")
        p, r = self.ps.pairs[i], self.rows.iloc[i]
        hazy, clear = _read_pair(p, self.ps.layout)
        if _io.sha256_array(hazy) != r.hazy_sha256 or _io.sha256_array(clear) != r.clear_sha256:
            raise PairsError(f"{p.hazy} or {p.clear} changed since the folder was opened")
        return Sample(p.tuple_id, "test", int(r.frame), int(r.draw), None, None, store.unit_from_uint8(hazy),
                      store.unit_from_uint8(clear), None, None)

    def close(self) -> None:
        pass


def open_pairs(root: str | Path, layout: str, *, name: str | None = None) -> PairSet:
    """The folder ``root`` of pairs laid out as ``layout``; ``name`` names the set in records and
    leaderboards, a safe name (:mod:`hazebench.names`; default: the folder's name made one).

    Raises
    ------
    PairsError
        An unknown layout, a folder without the layout's subfolders, no pair at all, an image
        that cannot be read, or a pair of two sizes (outside ``sots``'s crop).
    """
    root = Path(root)
    if name is not None:  # before any work: it names the leaderboard leaderboards/pairs-NAME.csv
        check_name(name, "the set name (--set-name)")
    matched = match_pairs(root, layout)
    if not matched.pairs:
        detail = f"; {len(matched.unmatched)} image(s) match nothing, e.g. {matched.unmatched[0]}" \
            if matched.unmatched else ""
        raise PairsError(f"{root} holds no {layout!r} pairs{detail}")
    return PairSet(root, layout, matched, load_protocol("pairs"), name or slug(root.resolve().name))
