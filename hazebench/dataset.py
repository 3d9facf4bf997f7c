"""Reading a generated dataset: ``open_dataset(DIR)``.

The format is specified in ``docs/dataset-format.md``. Opening checks that ``dataset.json``
(written last by the generator) is there, that ``manifest.parquet`` is the one it names
(sha256) and that every data file exists with its recorded size; every hazy image read is
checked against the manifest's pixel checksum. :meth:`HazyDataset.verify` hashes every file.

Samples come as float32 images in [0, 1], depth in metres and the transmission recomputed
exactly as the generator made it (``exp(-beta d / max d)`` from the stored lossless depth,
in float64, then float32).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np

from hazebench import _io, haze, store
from hazebench import manifest as manifest_columns
from hazebench.protocol import RESIZE_METHODS, Protocol, ProtocolError, recorded_protocol
from hazebench.sources.base import Frame
from hazebench.store import PLAN_FILE

__all__ = ["open_dataset", "HazyDataset", "SplitView", "Sample", "DatasetError", "INTERPOLATION", "resize_depth",
           "resize_unit"]

# a resize method's name -> its OpenCV interpolation flag
INTERPOLATION = {name: getattr(cv2, flag) for name, flag in RESIZE_METHODS.items()}


class DatasetError(ValueError):
    """A folder that is not a complete, intact hazebench dataset."""


@dataclasses.dataclass(frozen=True)
class Sample:
    """One hazy tuple. Images H x W x 3 float32 in [0, 1]; maps H x W float32. Each array is
    the sample's own and writable, but ``clear`` and ``depth`` from a view with
    ``shared_frames`` (:meth:`HazyDataset.split`): read-only, and shared by the frame's draws."""

    tuple_id: str
    split: str
    frame: int
    draw: int
    airlight: np.ndarray  # (3,) float32
    beta: float
    hazy: np.ndarray
    clear: np.ndarray
    depth: np.ndarray  # metres
    transmission: np.ndarray  # H x W, or H x W x 3 where the protocol's beta is per channel


def open_dataset(path: str | os.PathLike, *, check_pixels: bool = True) -> HazyDataset:
    """Open a dataset folder written by ``hazebench generate``.

    Parameters
    ----------
    path : path-like
        The folder.
    check_pixels : bool
        Check every hazy image read (and a PNG folder's transmission), and every frame's clear
        image and depth as stored (in a PNG folder the millimetre map), once for the frame's
        draws read one after another, against the manifest's checksums (about 1 ms each).

    Raises
    ------
    DatasetError
        The folder is missing, incomplete (an interrupted generation), of an unknown format
        version, or its manifest or files do not match ``dataset.json``.
    """
    return HazyDataset(Path(path), check_pixels=check_pixels)


class HazyDataset:
    """A generated dataset: ``ds.splits``, ``ds["test"]`` or ``ds.split("test", size=...)``."""

    def __init__(self, path: Path, *, check_pixels: bool = True):
        import pandas as pd

        self.path = path
        self.check_pixels = check_pixels
        info_path = path / store.INFO_FILE
        if not path.is_dir():
            raise DatasetError(f"dataset folder not found: {path}")
        if not info_path.exists():
            hint = ""
            if (path / store.JOBS_FILE).exists():
                hint = (" it holds the work of jobs (generate --shard K/N): when every job is done, run "
                        f"`hazebench merge {path}`")
            elif (path / PLAN_FILE).exists():
                hint = " it holds an interrupted generation: finish it with `hazebench generate ... --resume`"
            raise DatasetError(f"{path} is not a complete hazebench dataset (no dataset.json);{hint}")
        try:
            self.record: store.DatasetRecord = store.DatasetRecord.read(path)
        except store.RecordError as exc:
            raise DatasetError(str(exc)) from None
        rec = self.record
        _own_file(path, rec.manifest["path"], "dataset.json's manifest")
        for rel in rec.files:
            _own_file(path, rel, "dataset.json's list of data files")
        manifest_path = path / rec.manifest["path"]
        if not manifest_path.exists() or _io.sha256_file(manifest_path) != rec.manifest["sha256"]:
            raise DatasetError(f"{manifest_path} is missing or does not match the checksum in dataset.json")
        for rel, entry in rec.files.items():
            try:
                size = (path / rel).stat().st_size
            except FileNotFoundError:
                raise DatasetError(f"{path}: data file {rel} is missing") from None
            if size != entry["bytes"]:
                raise DatasetError(f"{path}: data file {rel} has {size} bytes, dataset.json records {entry['bytes']}")
        self.manifest = pd.read_parquet(manifest_path)
        _check_file_columns(path, self.manifest, rec.files)
        self.format = rec.format
        try:
            self.protocol: Protocol = recorded_protocol(rec.protocol, str(info_path))
        except ProtocolError as exc:
            raise DatasetError(str(exc)) from None
        self.fingerprint = rec.fingerprint
        _check_manifest(self.path, self.manifest, self.protocol, self.fingerprint)

    @property
    def info(self) -> dict[str, Any]:
        """``dataset.json`` as JSON (:meth:`hazebench.store.DatasetRecord.as_json`)."""
        return self.record.as_json()

    @property
    def splits(self) -> list[str]:
        return list(self.record.splits)

    def __getitem__(self, split: str) -> SplitView:
        return self.split(split)

    def split(self, name: str, *, size: tuple[int, int] | str | None = None,
              shared_frames: bool = False) -> SplitView:
        """The tuples of split ``name``.

        ``size``: ``None`` for the stored (native) size, ``(height, width)``, or ``"input"``
        for the protocol's model input size; images are resized with the protocol's
        ``image_resize`` method and maps with ``map_resize``.

        ``shared_frames``: the draws of a frame read one after another hand out one clear
        image and one depth map between them, read-only, made once for the frame (the harness
        reads so: lee2020 has four draws a frame, and converting and copying the frame's arrays
        for each draw cost 1-2 ms a tuple). By default every sample's arrays are its own and
        writable. ``torch()`` of such a view copies them into its tensors.
        """
        if name not in self.record.splits:
            raise DatasetError(f"{self.path} has no split {name!r}; it has {', '.join(self.splits)}")
        if size == "input":
            size = self.protocol.scoring.input_size
        elif size is not None and (
            isinstance(size, str) or len(size) != 2 or not all(isinstance(v, int) and v > 0 for v in size)
        ):
            raise DatasetError(f'size must be None, "input" or (height, width), got {size!r}')
        rows = self.manifest[self.manifest["split"] == name].reset_index(drop=True)
        return SplitView(self, name, rows, size, shared_frames=shared_frames)

    def verify(self, on_progress=None, *, files: bool = True) -> int:
        """The full check (``hazebench verify``): every data file against its checksum in
        dataset.json, then every tuple of every split read with its arrays checked against the
        manifest's checksums and its haze against the shard's own record. Returns the number of
        tuples read; raises :class:`DatasetError` naming the first damage found.
        ``on_progress(done, total)`` counts files, then tuples. ``files=False`` leaves out the
        files' checksums (``merge`` has just hashed every file)."""
        files = list(self.record.files.items()) if files else []
        total = len(files) + len(self.manifest)
        for k, (rel, entry) in enumerate(files):
            if _io.sha256_file(self.path / rel) != entry["sha256"]:
                raise DatasetError(f"{self.path}: data file {rel} does not match its checksum in dataset.json")
            if on_progress:
                on_progress(k + 1, total)
        done = len(files)
        for name in self.splits:
            view = self.split(name)
            view.check_pixels = True  # whatever this dataset was opened with
            for i in range(len(view)):
                view[i]
                done += 1
                if on_progress:
                    on_progress(done, total)
            view.close()
        return done - len(files)

    def __repr__(self) -> str:
        counts = ", ".join(f"{k} {v['tuples']}" for k, v in self.record.splits.items())
        p = self.protocol
        return f"<HazyDataset {self.path} protocol {p.name} v{p.version}, {self.format}: {counts} tuples>"



def _check_manifest(path: Path, manifest, protocol: Protocol, fingerprint: str) -> None:
    """The manifest against what made it: the fingerprint in dataset.json is the manifest's,
    and every tuple is one of the protocol's, once, with the airlight and beta the protocol
    draws for it (:func:`hazebench.haze.draw_parameters`): a manifest edited to claim other haze, other frames
    or a subset of another protocol is refused, whatever checksums were updated with it."""
    if store.dataset_fingerprint(manifest) != fingerprint:
        raise DatasetError(f"{path}: the fingerprint in dataset.json is not the manifest's: one of them was edited")
    if manifest.duplicated(["split", "frame", "draw"]).any() or manifest["tuple_id"].duplicated().any():
        raise DatasetError(f"{path}: the manifest lists a tuple twice")
    p = protocol
    for split, rows in manifest.groupby("split", sort=False):
        if split not in p.splits:
            raise DatasetError(f"{path}: the manifest has split {split!r}, which protocol {p.name!r} does not")
        allowed = None if p.splits[split] is None else set(p.splits[split])
        for r in rows.itertuples(index=False):
            if (allowed is not None and r.frame not in allowed) or not 0 <= r.draw < p.haze.draws_per_frame:
                raise DatasetError(f"{path}: tuple {r.tuple_id} (frame {r.frame}, draw {r.draw}) is not one of "
                                   f"protocol {p.name!r}'s {split} tuples")
            drawn = haze.draw_haze(p, r.frame, r.draw)
            air, beta = drawn.airlight, drawn.beta
            if not haze.draw_matches(p, drawn, [r.airlight_r, r.airlight_g, r.airlight_b], r.beta):
                raise DatasetError(
                    f"{path}: tuple {r.tuple_id} has airlight {[r.airlight_r, r.airlight_g, r.airlight_b]} and beta "
                    f"{r.beta} in the manifest, but protocol {p.name!r} draws {air.tolist()} and {beta} for it"
                )
            for column, value in haze.manifest_columns(p, drawn).items():
                if getattr(r, column, None) != value:
                    raise DatasetError(f"{path}: tuple {r.tuple_id} has {column} {getattr(r, column, None)} in the "
                                       f"manifest, but protocol {p.name!r} draws {value} for it")
    extra = sorted(set(haze.EXTRA_COLUMNS) & set(manifest.columns))
    used = set(haze.manifest_columns(p, haze.draw_haze(p, 0, 0)))
    if set(extra) != used:
        raise DatasetError(f"{path}: the manifest's haze columns {extra} are not those of protocol {p.name!r}'s "
                           f"options {sorted(used)}")


# the manifest's columns that name files of the dataset (transmission_file only in PNG datasets)
FILE_COLUMNS = manifest_columns.file_columns()


def _own_file(root: Path, rel: Any, where: str) -> None:
    """Refuse ``rel`` unless it is a relative path (``/``-separated, no ``..``, no empty part)
    that stays inside the dataset folder ``root`` once symbolic links are followed. Nothing
    outside is looked at, so the message says nothing of what is there."""
    if not isinstance(rel, str) or not rel or rel.startswith("/") or "\\" in rel or "\x00" in rel or any(
            part in ("", ".", "..") for part in rel.split("/")):
        raise DatasetError(f"{root}: {where} names {rel!r}, which is not a relative path inside the dataset: a "
                           "dataset reads only its own files (was it edited?)")
    if not (root / rel).resolve().is_relative_to(root.resolve()):
        raise DatasetError(f"{root}: {where} names {rel!r}, which leads outside the dataset (a symbolic link): a "
                           "dataset reads only its own files")


def _check_file_columns(root: Path, manifest, files: dict) -> None:
    """Every file a manifest row names must be one of dataset.json's data files (each checked by
    :func:`_own_file`, and hashed by ``verify``): a row edited to point elsewhere is refused,
    naming the tuple."""
    for column in FILE_COLUMNS:
        if column not in manifest.columns:
            continue
        for tuple_id, rel in zip(manifest["tuple_id"].tolist(), manifest[column].tolist()):
            if rel is None or (isinstance(rel, float) and rel != rel):  # no file (HDF5 has no transmission file)
                if column == "transmission_file":
                    continue
            if rel not in files:
                _own_file(root, rel, f"tuple {tuple_id}'s {column}")
                raise DatasetError(f"{root}: tuple {tuple_id}'s {column} names {rel!r}, which is not one of "
                                   "dataset.json's data files: a dataset reads only its own, checked files")


def resize_unit(arr: np.ndarray, size: tuple[int, int], interpolation: int) -> np.ndarray:
    """An image or map with values in [0, 1] brought to ``size = (height, width)`` and clipped
    back into [0, 1] (bicubic overshoots); returned as it is when it already has that size."""
    if arr.shape[:2] == tuple(size):
        return arr
    out = cv2.resize(arr, (size[1], size[0]), interpolation=interpolation)
    np.clip(out, 0, 1, out=out)
    return out


def resize_depth(depth: np.ndarray, size: tuple[int, int], interpolation: int) -> np.ndarray:
    """``depth`` brought to ``size = (height, width)`` without mixing missing pixels (0) into
    measured ones: a plain bilinear resize turns the edge of a hole into a blend of 0 and the
    true depth that reads as measured. Depth and its validity are resized alike and divided;
    an output pixel whose footprint is not wholly measured becomes missing. Dense depth (and
    nearest-neighbour resizing) is resized as it is, bit for bit."""
    hw = (size[1], size[0])
    valid = depth > 0
    if interpolation == cv2.INTER_NEAREST or valid.all():
        return cv2.resize(depth, hw, interpolation=interpolation)
    weight = cv2.resize(valid.astype(np.float32), hw, interpolation=interpolation)
    total = cv2.resize(np.where(valid, depth, 0).astype(np.float32), hw, interpolation=interpolation)
    out = np.zeros_like(total)
    full = weight > 0.999
    np.divide(total, weight, out=out, where=full)
    return out


def _own(arr: np.ndarray, handed_out: np.ndarray) -> np.ndarray:
    """``arr``, copied where it shares memory with ``handed_out``."""
    return arr.copy() if np.shares_memory(arr, handed_out) else arr


def _read_only(arr: np.ndarray) -> np.ndarray:
    """``arr`` made read-only (a view where it is the caller's own array that stays writable)."""
    view = arr.view()
    view.flags.writeable = False
    return view


class SplitView(Sequence):
    """Indexable tuples of one split; ``view[i]`` is a :class:`Sample`."""

    def __init__(self, ds: HazyDataset, name: str, rows, size: tuple[int, int] | None, *,
                 shared_frames: bool = False):
        self.ds, self.name, self.rows, self.size = ds, name, rows, size
        self.shared_frames = shared_frames  # HazyDataset.split's
        self.check_pixels = ds.check_pixels
        self._files: dict[str, h5py.File] = {}
        self._readers: dict[tuple[str, str], store.ChunkReader] = {}  # per shard file and dataset
        self._index: dict[str, dict[str, np.ndarray]] = {}  # per shard file: its tuple index arrays
        self._pid = os.getpid()
        self._frame_cache: tuple[Any, Any] = (None, None)
        self._derived: tuple[Any, dict] = (None, {})  # what haze took from the last frame read (_of_frame)
        self._records: list | None = None  # the rows as named tuples, made on first use (_row)
        self._image_interp = INTERPOLATION[ds.protocol.scoring.image_resize]
        self._map_interp = INTERPOLATION[ds.protocol.scoring.map_resize]

    def __len__(self) -> int:
        return len(self.rows)

    def _row(self, i: int):
        """Row ``i`` of the manifest as a named tuple: attribute access on a pandas row
        (``rows.iloc[i].frame``) cost about 0.8 ms a tuple, a tenth of reading it. The rows are
        taken once, on the first read: a view does not see later edits of ``rows``."""
        if self._records is None:
            self._records = list(self.rows.itertuples(index=False, name="ManifestRow"))
        return self._records[i]

    def _check(self, what: str, arr: np.ndarray, expected: str) -> None:
        """An array read back against its checksum in the manifest (when checking pixels)."""
        if self.check_pixels and _io.sha256_array(arr) != expected:
            raise DatasetError(f"{self.ds.path}: {what} does not match its checksum")

    def __getstate__(self):
        # open HDF5 files cannot be pickled (DataLoader workers started by spawn): reopen there
        state = self.__dict__.copy()
        state["_files"], state["_frame_cache"], state["_index"], state["_readers"] = {}, (None, None), {}, {}
        state["_derived"], state["_records"] = (None, {}), None  # named tuples of a class made here
        return state

    def _h5(self, rel: str) -> h5py.File:
        if self._pid != os.getpid():  # h5py handles must not cross a fork (DataLoader workers)
            self._files, self._readers, self._pid = {}, {}, os.getpid()
        if rel not in self._files:
            try:
                self._files[rel] = h5py.File(self.ds.path / rel, "r")
            except OSError as exc:
                raise DatasetError(f"{self.ds.path / rel} cannot be opened as HDF5, the file is damaged ({exc}); "
                                   "regenerate the dataset or restore the file") from None
        return self._files[rel]

    def _chunk(self, rel: str, name: str, row) -> np.ndarray:
        """Row ``row`` of dataset ``name`` in shard file ``rel`` (:class:`hazebench.store.ChunkReader`)."""
        key = (rel, name)
        reader = self._readers.get(key) if self._pid == os.getpid() else None
        if reader is None:
            reader = self._readers[key] = store.ChunkReader(self._h5(rel)[name])
        return reader.read(row)

    def _check_index(self, r) -> None:
        """The shard's own record of tuple ``r`` (frame, draw, airlight, beta) against the
        manifest's: a manifest that says other haze than the pixels were made with, or a damaged
        index array, is refused here."""
        if r.file not in self._index:
            f = self._h5(r.file)
            try:
                self._index[r.file] = {k: f[k][()] for k in ("frame", "tuple_frame", "draw", "airlight", "beta")}
            except (KeyError, OSError, ValueError) as exc:
                raise DatasetError(f"{self.ds.path / r.file}: its tuple index cannot be read ({exc}); the file is "
                                   "damaged") from None
        idx = self._index[r.file]
        row, frame_row = int(r.row), int(r.frame_row)
        try:
            shard = (int(idx["tuple_frame"][row]), int(idx["draw"][row]), [float(a) for a in idx["airlight"][row]],
                     float(idx["beta"][row]), int(idx["frame"][frame_row]))
        except IndexError:
            shard = None
        manifest = (int(r.frame), int(r.draw), [float(r.airlight_r), float(r.airlight_g), float(r.airlight_b)],
                    float(r.beta), int(r.frame))
        if shard != manifest:
            names = ("frame", "draw", "airlight", "beta", "frame of its frame row")
            what = "its row is missing" if shard is None else ", ".join(
                f"{n} {a} in the shard, {b} in the manifest" for n, a, b in zip(names, shard, manifest) if a != b)
            raise DatasetError(f"{self.ds.path}: tuple {r.tuple_id} in {r.file} does not match the manifest ({what})")

    def frame(self, i: int) -> Frame:
        """The clear image (uint8) and depth (float32 metres) of tuple ``i``'s frame, as stored,
        checked against the manifest: what haze made on the fly from this dataset starts from
        (:func:`hazebench.online.dataset_frames`). HDF5 keeps the source's depth bit for bit;
        PNG keeps it in whole millimetres."""
        r = self._row(i)
        try:
            clear, depth = self._stored_frame(r)
        except store.StoreError as exc:
            raise DatasetError(str(exc)) from None
        return Frame(int(r.frame), str(r.frame_name), clear.copy(), depth.copy())

    def _of_frame(self, r, what: str, make):
        """What ``make()`` derives from row ``r``'s frame (its clear image and depth), made once
        for the frame's consecutive draws."""
        key = (r.clear_file, int(r.frame_row))
        if self._derived[0] != key:
            self._derived = (key, {})
        made = self._derived[1]
        if what not in made:
            made[what] = make()
        return made[what]

    def _stored_frame(self, r) -> tuple[np.ndarray, np.ndarray]:
        """Row ``r``'s frame as stored, its clear image (uint8) and depth (float32 metres),
        checked against the manifest; read once for the frame's draws, which follow one another
        (kept here: callers copy what they hand out). Raises :class:`store.StoreError`."""
        key = (r.clear_file, int(r.frame_row))
        if self._frame_cache[0] != key:
            if self.ds.format == "hdf5":
                clear = self._chunk(r.clear_file, "clear", r.frame_row)
                stored = depth = self._chunk(r.depth_file, "depth", r.frame_row)
            else:  # PNG keeps the depth in whole millimetres, its checksum of those
                clear = store.read_png(self.ds.path / r.clear_file, colour=True)
                stored = store.read_png(self.ds.path / r.depth_file, colour=False)
                depth = store.depth_from_png(stored)
            self._check(f"clear image of frame {r.frame}", clear, r.clear_sha256)
            self._check(f"depth of frame {r.frame}", stored, r.stored_depth_sha256)
            self._frame_cache = (key, (clear, depth))
        return self._frame_cache[1]

    def _read(self, r) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        try:
            clear, depth = self._stored_frame(r)
            if self.ds.format == "hdf5":
                self._check_index(r)
                hazy, t = self._chunk(r.file, "hazy", r.row), None
            else:
                hazy = store.read_png(self.ds.path / r.file, colour=True)
                t16 = store.read_png(self.ds.path / r.transmission_file, colour=haze.per_channel(self.ds.protocol))
                self._check(f"transmission of tuple {r.tuple_id}", t16, r.transmission_sha256)
                t = store.transmission_from_png(t16)
        except store.StoreError as exc:
            raise DatasetError(str(exc)) from None
        # clear is converted (copied) by the caller; depth is handed out, so copy it (shared
        # frames: made read-only by the caller instead)
        return hazy, clear, depth if self.shared_frames else depth.copy(), t

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if not -len(self) <= i < len(self):
            raise IndexError(f"split {self.name!r} has {len(self)} tuples, index {i} is out of range")
        r = self._row(i)
        hazy8, clear8, depth, t = self._read(r)
        self._check(f"hazy image of tuple {r.tuple_id}", hazy8, r.hazy_sha256)
        if self.check_pixels and self.ds.protocol.haze.airlight_estimate is not None:
            estimated = self._of_frame(r, "airlight", lambda: haze.frame_airlight(self.ds.protocol, clear8).tolist())
            if [r.airlight_r, r.airlight_g, r.airlight_b] != estimated:  # what generate took from this clear image
                raise DatasetError(f"{self.ds.path}: tuple {r.tuple_id} has airlight "
                                   f"{[r.airlight_r, r.airlight_g, r.airlight_b]} in the manifest, but its clear image "
                                   f"gives {estimated} (protocol {self.ds.protocol.name!r} estimates it)")
        if t is None:  # HDF5: recomputed exactly as the generator made it
            protocol = self.ds.protocol
            seen = None
            if haze.needs_haze_depth(protocol):  # the depth the haze saw
                # a copy where the rule leaves the depth as it is: the memo must not share the
                # array this sample hands out, which its caller may change
                seen = self._of_frame(r, "seen", lambda: _own(haze.haze_depth(protocol, clear8, depth), depth))
            of = self._of_frame(r, "transmission", lambda: haze.frame_transmission(protocol, depth, seen=seen))
            t = of(haze.draw_haze(protocol, int(r.frame), int(r.draw)), depth).astype(np.float32)
        hazy = store.unit_from_uint8(hazy8)
        if self.size is not None:
            hazy = resize_unit(hazy, self.size, self._image_interp)
            t = resize_unit(t, self.size, self._map_interp)
        if self.shared_frames:  # made once for the frame's draws, read-only
            clear, depth = self._of_frame(r, "frame",
                                          lambda: tuple(map(_read_only, self._as_handed_out(clear8, depth))))
        else:
            clear, depth = self._as_handed_out(clear8, depth)
        air = np.array([r.airlight_r, r.airlight_g, r.airlight_b], np.float32)
        return Sample(r.tuple_id, self.name, int(r.frame), int(r.draw), air, float(r.beta), hazy, clear, depth, t)

    def _as_handed_out(self, clear8: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A frame's clear image (float32 in [0, 1]) and depth, at this view's size."""
        clear = store.unit_from_uint8(clear8)
        if self.size is not None:
            clear = resize_unit(clear, self.size, self._image_interp)
            depth = resize_depth(depth, self.size, self._map_interp)
        return clear, depth

    def torch(self):
        """This split as a ``torch.utils.data.Dataset`` of dicts of CHW tensors (needs torch)."""
        try:
            import torch  # noqa: F401
        except ImportError:  # pragma: no cover - depends on the environment
            raise ImportError("SplitView.torch() needs torch: pip install 'hazebench[nets]'") from None
        from hazebench._torch_data import TorchSplit

        return TorchSplit(self)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files, self._readers = {}, {}
