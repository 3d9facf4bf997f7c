"""The ``hazebench`` command line: the only place that knows about paths, exit codes and
progress bars.

Errors raised by hazebench (``ValueError`` and its subclasses, ``OSError``) become one
clear line on stderr and exit code 2; ``--debug`` shows the full traceback instead.
Ctrl-C exits with 130 after cleaning up.
"""

from __future__ import annotations

import json
import os
import sys

import click

from hazebench import __version__


class _Group(click.Group):
    """A click group that turns our errors into one line unless --debug was given."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (ValueError, OSError) as exc:
            if ctx.find_root().params.get("debug"):
                raise
            click.echo(f"hazebench: error: {exc}", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="hazebench")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
def main(debug: bool) -> None:
    """hazebench: synthetic hazy datasets and a benchmark for dehazing and depth in haze.

    Haze follows the atmospheric scattering model of Lee et al. (ICRA 2020),
    I = J t + alpha (1 - t) with t = exp(-beta d / max d); scores follow the exact
    definitions in docs/metrics.md.
    """


# -- protocols ------------------------------------------------------------------------------


@main.group(cls=_Group)
def protocols() -> None:
    """List and show protocols (built-in names or paths to .toml files)."""


@protocols.command("list")
def protocols_list() -> None:
    """The built-in protocols."""
    from hazebench.protocol import builtin_protocols, load_protocol

    rows = []
    for name in builtin_protocols():
        p = load_protocol(name)
        splits = ", ".join(f"{s} {len(f) if f is not None else 'all'}" for s, f in p.splits.items())
        rows.append((p.name, f"v{p.version}", p.source, splits, f"x{p.haze.draws_per_frame}", p.description))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        click.echo("  ".join(c.ljust(w) for c, w in zip(r[:5], widths)) + "  " + r[5])


@protocols.command("show")
@click.argument("name")
@click.option("--json", "as_json", is_flag=True, help="The whole resolved protocol as JSON (frame lists included).")
def protocols_show(name: str, as_json: bool) -> None:
    """One protocol: NAME of a built-in one, or the path of a .toml file."""
    from hazebench.protocol import load_protocol

    p = load_protocol(name)
    if as_json:
        click.echo(json.dumps(p.as_dict(), indent=1))
        return
    h, s = p.haze, p.scoring
    click.echo(f"{p.name} (version {p.version}) from {p.path}")
    click.echo(f"  {p.description}")
    click.echo(f"  source: {p.source}, seed {p.seed}" + (f", rooms seed {p.rooms.seed} at {p.rooms.size[0]} x {p.rooms.size[1]}" if p.rooms else ""))
    click.echo(f"  haze: {h.draws_per_frame} draws per frame, airlight ~ U{list(h.airlight)} ({h.airlight_channels}), "
               f"beta ~ U{list(h.beta)}, depth normalised by {h.depth_normalisation}, made at {h.size} size")
    dss = "native" if s.depth_score_size is None else f"{s.depth_score_size[0]} x {s.depth_score_size[1]}"
    click.echo(f"  scoring: input {s.input_size[0]} x {s.input_size[1]} ({s.image_resize}), images scored at "
               f"{s.image_score_size[0]} x {s.image_score_size[1]}, depth at {dss} ({s.map_resize}); "
               f"SSIM {s.ssim_flavour}, depth range {list(s.depth_range)} m, {s.depth_aggregation}")
    for split, frames in p.splits.items():
        if frames is None:
            click.echo(f"  {split}: every frame of the source")
        else:
            head = ", ".join(map(str, frames[:8])) + (", ..." if len(frames) > 8 else "")
            click.echo(f"  {split}: {len(frames)} frames [{head}]")


# -- generate -------------------------------------------------------------------------------

_DEFAULT_PROTOCOL = {"rooms": "rooms", "nyu": "lee2020", "folder": "folder"}


def _open_source(kind: str, protocol, nyu, folder, depth_scale, depth_suffix, pattern):
    from hazebench.sources import FolderSource, NYUSource, RoomsSource

    if kind == "nyu":
        if nyu is None:
            raise click.UsageError("--source nyu needs --nyu PATH (nyu_depth_v2_labeled.mat; see `hazebench fetch-nyu`)")
        return NYUSource(nyu)
    if kind == "folder":
        if folder is None:
            raise click.UsageError("--source folder needs --folder DIR")
        return FolderSource(folder, depth_scale=depth_scale, depth_suffix=depth_suffix, pattern=pattern)
    if protocol.rooms is None:  # pragma: no cover - the protocol loader guarantees it
        raise click.UsageError(f"protocol {protocol.name!r} has no [rooms] table")
    return RoomsSource(seed=protocol.rooms.seed, size=protocol.rooms.size)


@main.command()
@click.option("--protocol", "protocol_name", metavar="NAME|PATH",
              help="Protocol name or .toml path [default: rooms, or lee2020 with --nyu, folder with --folder].")
@click.option("--source", "source_kind", type=click.Choice(["nyu", "folder", "rooms"]),
              help="Where frames come from [default: the protocol's].")
@click.option("--nyu", type=click.Path(dir_okay=False, path_type=str), help="nyu_depth_v2_labeled.mat.")
@click.option("--folder", type=click.Path(file_okay=False, path_type=str), help="A folder of RGB + depth files.")
@click.option("--depth-scale", type=float, help="Folder source: 16-bit PNG depth units per metre (1000 = mm).")
@click.option("--depth-suffix", default="_depth", show_default=True, help="Folder source: depth file suffix after NAME.")
@click.option("--pattern", default="*", show_default=True, help="Folder source: glob on RGB file names.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=str), help="Dataset folder to write.")
@click.option("--split", "split_names", metavar="A,B", help="Comma-separated splits to make [default: all].")
@click.option("--workers", type=click.IntRange(min=1), default=min(4, os.cpu_count() or 1), show_default=True,
              help="Processes making shards in parallel; the output does not depend on it.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run in --out (same arguments).")
@click.option("--format", "fmt", type=click.Choice(["hdf5", "png"]), default="hdf5", show_default=True)
@click.option("--limit", type=click.IntRange(min=1), help="Only the first N frames of each split.")
@click.option("--skip-bad", is_flag=True, help="Skip and list bad frames instead of stopping at the first.")
@click.option("--frames-per-shard", type=click.IntRange(min=1), default=32, show_default=True,
              help="Frames per HDF5 file and unit of work (part of the dataset's identity).")
def generate(protocol_name, source_kind, nyu, folder, depth_scale, depth_suffix, pattern, out, split_names,
             workers, resume, fmt, limit, skip_bad, frames_per_shard) -> None:
    """Make a hazy dataset from RGB-D frames, as a protocol says.

    With no source given it renders the built-in rooms: no download needed.

    \b
      hazebench generate --out demo
      hazebench generate --protocol lee2020 --nyu nyu_depth_v2_labeled.mat --out nyu-haze
      hazebench generate --source folder --folder my-rgbd --depth-scale 1000 --out mine
    """
    from hazebench.generate import generate as run_generate
    from hazebench.progress import Progress
    from hazebench.protocol import load_protocol

    if source_kind is None:
        source_kind = "nyu" if nyu else "folder" if folder else None
    if protocol_name is None:
        protocol_name = _DEFAULT_PROTOCOL[source_kind or "rooms"]
    protocol = load_protocol(protocol_name)
    source_kind = source_kind or protocol.source
    if source_kind != protocol.source:
        raise click.UsageError(
            f"protocol {protocol.name!r} indexes frames of the {protocol.source!r} source, not {source_kind!r}"
        )
    source = _open_source(source_kind, protocol, nyu, folder, depth_scale, depth_suffix, pattern)
    splits = [s.strip() for s in split_names.split(",") if s.strip()] if split_names else None

    bar = Progress(f"generate {protocol.name}", "tuples")
    try:
        summary = run_generate(
            protocol, source, out, splits=splits, workers=workers, fmt=fmt, resume=resume, limit=limit,
            skip_bad=skip_bad, frames_per_shard=frames_per_shard, on_progress=bar.update,
        )
    except KeyboardInterrupt:
        bar.close()
        click.echo(f"hazebench: interrupted; complete shards are kept in {out}: run the same command with "
                   "--resume to continue", err=True)
        sys.exit(130)
    bar.close()
    if summary.already_complete:
        click.echo(f"{out} is already complete: {summary.tuples} tuples of protocol {protocol.name} v{protocol.version}")
        return
    rate = summary.tuples / summary.seconds if summary.seconds > 0 else float("inf")
    skipped = f", {len(summary.skipped)} bad frames skipped (listed in dataset.json)" if summary.skipped else ""
    click.echo(
        f"made {summary.tuples} tuples from {summary.frames} frames of protocol {protocol.name} v{protocol.version} "
        f"in {summary.seconds:.1f} s ({rate:.1f} tuples/s, {summary.bytes_written / 1e6:.1f} MB){skipped} -> {out}"
    )


# -- fetch-nyu ------------------------------------------------------------------------------


@main.command("fetch-nyu")
@click.option("--out", "out_dir", default="nyu", show_default=True, type=click.Path(file_okay=False, path_type=str),
              help="Folder for nyu_depth_v2_labeled.mat and splits.mat.")
@click.option("--url", "labeled_url", metavar="URL", help="Where to get the labeled .mat [default: the NYU server].")
@click.option("--splits-url", metavar="URL", help="Where to get splits.mat [default: the NYU server].")
def fetch_nyu(out_dir: str, labeled_url: str | None, splits_url: str | None) -> None:
    """Download the NYU-Depth V2 labeled set (2.8 GB) and its official split.

    An interrupted download resumes where it stopped when run again.
    """
    from pathlib import Path

    from hazebench.fetch import KNOWN_FILES, NYU_LABELED_URL, NYU_SPLITS_URL, download
    from hazebench.progress import Progress
    from hazebench.sources import NYUSource, read_nyu_splits

    out = Path(out_dir)
    paths = {}
    for name, url in (("splits.mat", splits_url or NYU_SPLITS_URL), ("nyu_depth_v2_labeled.mat", labeled_url or NYU_LABELED_URL)):
        known = KNOWN_FILES[name]
        bar = Progress(f"fetch {name}", "MB")
        try:
            paths[name] = download(url, out / name, expected_bytes=known["bytes"], expected_sha256=known["sha256"],
                                   on_progress=lambda done, total: bar.update(done // 1_000_000, total // 1_000_000))
        except KeyboardInterrupt:
            bar.close()
            click.echo(f"hazebench: interrupted; run the same command again to resume {name}", err=True)
            sys.exit(130)
        bar.close()
    read_nyu_splits(paths["splits.mat"])
    n = len(NYUSource(paths["nyu_depth_v2_labeled.mat"]))  # the layout is checked on open
    click.echo(f"{paths['nyu_depth_v2_labeled.mat']} ({n} frames) and {paths['splits.mat']} are ready:")
    click.echo(f"  hazebench generate --protocol lee2020 --nyu {paths['nyu_depth_v2_labeled.mat']} --out nyu-haze")


if __name__ == "__main__":  # pragma: no cover
    main()
