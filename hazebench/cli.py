"""The ``hazebench`` command line: the only place that knows about paths, exit codes and
progress bars.

Errors raised by hazebench (``ValueError`` and its subclasses, ``OSError``) become one
clear line on stderr and exit code 2; ``--debug`` shows the full traceback instead.
Ctrl-C exits with 130 after cleaning up.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

import click

from hazebench import __version__, run_record
from hazebench.depth_options import ALIGN_HELP, CROP_HELP, DEPTH_ALIGNMENTS, DEPTH_CROPS, DepthOptions
from hazebench.pairs import LAYOUTS as PAIR_LAYOUTS
from hazebench.protocol import SOURCE_KINDS
from hazebench.store import DEFAULT_FRAMES_PER_SHARD, FORMATS

# the sources of RGB-D frames (published pairs are scored with evaluate --layout, not generated)
FRAME_SOURCES = tuple(k for k in SOURCE_KINDS if k != "pairs")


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


@contextlib.contextmanager
def _interruptible(says: str | Callable[[], str], *bars):
    """Ctrl-C inside: close the progress ``bars``, say what was kept and how to go on (``says``,
    or what it returns when called then), and exit with 130, the shell's code for it."""
    try:
        yield
    except KeyboardInterrupt:
        for bar in bars:
            bar.close()
        click.echo(f"hazebench: interrupted; {says() if callable(says) else says}", err=True)
        sys.exit(130)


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
    from hazebench.protocol import protocols_table

    click.echo("\n".join(protocols_table()))


@protocols.command("show")
@click.argument("name")
@click.option("--json", "as_json", is_flag=True, help="The whole resolved protocol as JSON (frame lists included).")
def protocols_show(name: str, as_json: bool) -> None:
    """One protocol: NAME of a built-in one, or the path of a .toml file."""
    from hazebench.protocol import load_protocol

    p = load_protocol(name)
    click.echo(json.dumps(p.as_dict(), indent=1) if as_json else "\n".join(p.describe()))


# -- generate -------------------------------------------------------------------------------

def _source_files(f):
    """The options that say where a source's files are (generate and realism share them)."""
    for opt in reversed([
        click.option("--nyu", type=click.Path(dir_okay=False, path_type=str), help="nyu_depth_v2_labeled.mat."),
        click.option("--folder", type=click.Path(file_okay=False, path_type=str),
                     help="A folder of RGB + depth files."),
        click.option("--depth-scale", type=float, help="Folder source: 16-bit PNG depth units per metre (1000 = mm)."),
        click.option("--depth-suffix", default="_depth", show_default=True,
                     help="Folder source: depth file suffix after NAME."),
        click.option("--pattern", default="*", show_default=True, help="Folder source: glob on RGB file names."),
    ]):
        f = opt(f)
    return f


@main.command()
@click.option("--protocol", "protocol_name", metavar="NAME|PATH",
              help="Protocol name or .toml path [default: the source's own (hazebench protocols list)].")
@click.option("--source", "source_kind", type=click.Choice(FRAME_SOURCES),
              help="Where frames come from [default: the protocol's].")
@_source_files
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=str), help="Dataset folder to write.")
@click.option("--split", "split_names", metavar="A,B", help="Comma-separated splits to make [default: all].")
@click.option("--workers", type=click.IntRange(min=1), default=min(4, os.cpu_count() or 1), show_default=True,
              help="Processes making shards in parallel; the output does not depend on it.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run in --out (same arguments).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="hdf5", show_default=True)
@click.option("--limit", type=click.IntRange(min=1), help="Only the first N frames of each split.")
@click.option("--skip-bad", is_flag=True, help="Skip and list bad frames instead of stopping at the first.")
@click.option("--frames-per-shard", type=click.IntRange(min=1), default=DEFAULT_FRAMES_PER_SHARD, show_default=True,
              help="Frames per HDF5 file and unit of work (part of the dataset's identity).")
@click.option("--shard", metavar="K/N",
              help="Make only job K of N's shards (K = 1..N, e.g. $SLURM_ARRAY_TASK_ID/N); every job with the same "
                   "other arguments and --out, then `hazebench merge OUT`.")
def generate(protocol_name, source_kind, nyu, folder, depth_scale, depth_suffix, pattern, out, split_names,
             workers, resume, fmt, limit, skip_bad, frames_per_shard, shard) -> None:
    """Make a hazy dataset from RGB-D frames, as a protocol says.

    With no source given it renders the built-in rooms: no download needed.

    \b
      hazebench generate --out demo
      hazebench generate --protocol lee2020 --nyu nyu_depth_v2_labeled.mat --out nyu-haze
      hazebench generate --source folder --folder my-rgbd --depth-scale 1000 --out mine
      hazebench generate --source folder --folder big --out big-haze --shard 3/8 --resume   # job 3 of 8
    """
    from hazebench.generate import generate as run_generate
    from hazebench.jobs import parse_job
    from hazebench.progress import Progress
    from hazebench.sources import protocol_and_source

    job = parse_job(shard)  # before anything is opened: a bad K/N is one line
    protocol, source = protocol_and_source(protocol_name, source_kind, nyu=nyu, folder=folder,
                                           depth_scale=depth_scale, depth_suffix=depth_suffix, pattern=pattern)
    splits = [s.strip() for s in split_names.split(",") if s.strip()] if split_names else None

    bar = Progress(f"generate {protocol.name}" + (f" (job {job})" if job else ""), "tuples")
    with _interruptible(f"complete shards are kept in {out}: run the same command with --resume to continue", bar):
        summary = run_generate(
            protocol, source, out, splits=splits, workers=workers, fmt=fmt, resume=resume, limit=limit,
            skip_bad=skip_bad, frames_per_shard=frames_per_shard, on_progress=bar.update, shard=job,
        )
    bar.close()
    click.echo(summary.describe(protocol))


@main.command()
@click.argument("data", type=click.Path(file_okay=False, path_type=str))
def verify(data) -> None:
    """Check a generated dataset completely: every data file against its checksum in
    dataset.json, then every tuple read back with its arrays against the manifest's checksums
    and its haze against the shard's own record. Exit 0 only when all of it holds."""
    from hazebench.dataset import open_dataset
    from hazebench.progress import Progress

    ds = open_dataset(data)
    bar = Progress(f"verify {data}", "items")
    try:
        n = ds.verify(on_progress=bar.update)
    finally:
        bar.close()
    click.echo(f"{data}: intact ({len(ds.record.files)} data files and {n} tuples checked; fingerprint "
               f"{ds.fingerprint[:12]})")


# -- fetch-nyu ------------------------------------------------------------------------------


@main.command("fetch-nyu")
@click.option("--out", "out_dir", default="nyu", show_default=True, type=click.Path(file_okay=False, path_type=str),
              help="Folder for nyu_depth_v2_labeled.mat and splits.mat.")
@click.option("--url", "labeled_url", metavar="URL", help="Where to get the labeled .mat [default: the NYU server].")
@click.option("--splits-url", metavar="URL", help="Where to get splits.mat [default: the NYU server].")
def fetch_nyu(out_dir: str, labeled_url: str | None, splits_url: str | None) -> None:
    """Download the NYU-Depth V2 labeled set (2.8 GB) and its official split.

    An interrupted download resumes where it stopped when run again; a partial file that
    cannot be the right one is removed (with a notice) and fetched again from the start.
    """
    from hazebench import fetch
    from hazebench.progress import Progress

    bars: dict[str, Progress] = {}  # one per file; the newest is the one drawing

    def progress(name: str, done: int, total: int) -> None:
        if name not in bars:
            if bars:
                bars[next(reversed(bars))].close()
            bars[name] = Progress(f"fetch {name}", "MB")
        bars[name].update(done // 1_000_000, total // 1_000_000)

    try:
        with _interruptible("run the same command again to resume"):
            files = fetch.fetch_nyu(out_dir, labeled_url=labeled_url, splits_url=splits_url, on_progress=progress,
                                    on_notice=lambda line: click.echo(f"hazebench: {line}", err=True))
    finally:
        if bars:
            bars[next(reversed(bars))].close()
    for line in fetch.nyu_summary(files):
        click.echo(line)


# -- models, evaluate, leaderboards -----------------------------------------------------------


@main.group(cls=_Group)
def models() -> None:
    """The model registry (entry-point group hazebench.models)."""


@models.command("list")
def models_list() -> None:
    """Every registered model and what it predicts."""
    from hazebench.models import describe_registered

    rows = describe_registered()
    width = max((len(r["name"]) for r in rows), default=4)
    for r in rows:
        if r["error"]:
            what = f"({r['error']})"
        else:
            outs = ", ".join(r["outputs"]) if r["outputs"] else "(does not say)"
            what = outs + (" (depth up to scale)" if r["depth_scale_free"] else "") + (
                " (needs --weights)" if r["needs_weights"] else "")
        click.echo(f"{r['name'].ljust(width)}  {what}  [{r['target']}]")


def _summary_table(record) -> str:
    from hazebench.harness import METRICS

    lines = [f"{'metric':<20} {'mean':>9}  {'95% CI':<21} {'n':>5}"]
    for m in METRICS:
        a = record["aggregates"][m]
        if a["n"] == 0:
            continue
        ci = "(one frame: none)" if math.isnan(a["ci_low"]) else f"[{a['ci_low']:.4f}, {a['ci_high']:.4f}]"
        lines.append(f"{m:<20} {a['mean']:9.4f}  {ci:<21} {a['n']:5d}")
    return "\n".join(lines)


# a model's own keyword arguments (evaluate, dehaze): examples in the commands' docstrings
_MODEL_PARAMS = click.option("--set", "sets", multiple=True, metavar="NAME=VALUE",
                             help="One of the model's own parameters, e.g. --set omega=0.8 (repeatable; an unknown "
                                  "name lists the model's).")


@main.command()
@click.option("--model", "model_spec", required=True, metavar="SPEC",
              help="A registered name (hazebench models list), package.module:attr or path/to/file.py:attr.")
@click.option("--data", required=True, type=click.Path(file_okay=False, path_type=str),
              help="A generated dataset, or with --layout a folder of published hazy / clear pairs.")
@click.option("--layout", type=click.Choice(sorted(PAIR_LAYOUTS)),
              help="--data is a folder of published pairs laid out so: sots (RESIDE SOTS), hsts, ntire (O-HAZE, "
                   "I-HAZE, NH-HAZE, Dense-Haze), same-name (hazy/ and GT/); dehazing metrics only.")
@click.option("--set-name", metavar="NAME", help="With --layout: the set's name in records and leaderboards "
                                                 "[default: the folder's name].")
@click.option("--split", default="test", show_default=True)
@click.option("--weights", type=click.Path(path_type=str),
              help="Weights file for the model (or the folder a model loads, e.g. one saved with save_pretrained).")
@click.option("--limit", type=click.IntRange(min=1),
              help="Only the first N tuples (no leaderboard row unless --leaderboard).")
@click.option("--out", type=click.Path(file_okay=False, path_type=str),
              help="Results folder [default: results/MODEL_PROTOCOL_SPLIT, plus _wSHA for --weights, _limitN].")
@click.option("--leaderboard", type=click.Path(dir_okay=False, path_type=str),
              help="Leaderboard CSV to update [default: leaderboards/PROTOCOL.csv].")
@click.option("--no-leaderboard", is_flag=True, help="Do not touch any leaderboard.")
@click.option("--batch-size", type=click.IntRange(min=1), default=1, show_default=True,
              help="Images per predict_batch call, for models that define it.")
@_MODEL_PARAMS
@click.option("--flavour", metavar="NAME",
              help="Score SSIM and PSNR in another tool's image-metric convention instead of the protocol's "
                   "ssim_flavour (dehazeformer, y-bt601, matlab, uint8, ...; docs/metrics.md; an unknown name lists "
                   "them all): recorded, with a results folder and a leaderboard row of its own.")
@click.option("--shard", metavar="K/N",
              help="Score only job K of N's tuples (K = 1..N) into a part in --out, no leaderboard row; when every "
                   "job is done, `hazebench merge OUT`.")
@click.option("--depth-align", type=click.Choice(DEPTH_ALIGNMENTS), default="auto", show_default=True,
              help=ALIGN_HELP)
@click.option("--depth-crop", type=click.Choice(DEPTH_CROPS), default="none", show_default=True, help=CROP_HELP)
@click.option("--depth-cap", type=click.FloatRange(min=0, min_open=True), metavar="METRES",
              help="Cap the scored depth at METRES after alignment (a disparity clamped at 1/METRES) [default: "
                   "the protocol's largest valid depth].")
def evaluate(model_spec, data, layout, set_name, split, weights, limit, out, leaderboard, no_leaderboard, batch_size,
             sets, shard, depth_align, depth_crop, depth_cap, flavour) -> None:
    """Score a model on a generated dataset with hazebench's exact metrics.

    \b
      hazebench evaluate --model dcp --data demo
      hazebench evaluate --model my_model.py:MyModel --data nyu-haze --weights w.pt
      for w in 0.7 0.8 0.9 0.95; do hazebench evaluate --model dcp --data demo --set omega=$w; done
      hazebench evaluate --model dcp --data big-haze --out results/dcp-big --shard 2/8   # job 2 of 8
      hazebench evaluate --model dcp --data SOTS/indoor --layout sots     # published pairs
      hazebench evaluate --model dcp --data demo --flavour dehazeformer   # SSIM as DehazeFormer computes it
      hazebench evaluate --model hf-depth --weights da-v2-small --data demo --depth-crop eigen
    """
    from hazebench.harness import evaluate as run_evaluate
    from hazebench.jobs import parse_job
    from hazebench.models import parse_model_params
    from hazebench.progress import Progress

    job = parse_job(shard)
    params = parse_model_params(model_spec, sets)
    depth = DepthOptions(align=depth_align, crop=depth_crop, cap=depth_cap)
    bar = Progress(f"evaluate {model_spec}" + (f" (job {job})" if job else ""), "tuples")
    with _interruptible("nothing was written", bar):
        result = run_evaluate(model_spec, data, split=split, weights=weights, limit=limit, out=out, flavour=flavour,
                              batch_size=batch_size, on_progress=bar.update, params=params, shard=job,
                              layout=layout, set_name=set_name, depth=depth)
    bar.close()
    if job:
        click.echo(result.job_summary(job))
        return
    rec = result.record
    _say_unmatched(rec, data, result.out)
    scaling = rec["model"]["depth_scaling"]
    _say_run(rec, result.out, f"{rec['dataset']['tuples_scored']} {'pairs' if layout else 'tuples'}, "
             f"{1e3 * rec['seconds_per_image']:.1f} ms per image" + (f", depth scaling: {scaling}" if scaling else "")
             + (f" ({depth.describe()})" if scaling and depth.describe() else ""),
             limited=limit is not None, leaderboard=leaderboard, no_leaderboard=no_leaderboard)


def _say_unmatched(rec, data, out) -> None:
    """A published set's images that belong to no pair: listed (ten, then how many more), never
    silently dropped."""
    if rec["dataset"].get("unmatched"):
        um = rec["dataset"]["unmatched"]
        click.echo(f"hazebench: {len(um)} image(s) of {data} belong to no pair and were not scored (all in "
                   f"{out}/run.json):", err=True)
        for line in um[:10]:
            click.echo(f"  {line}", err=True)
        if len(um) > 10:
            click.echo(f"  ... and {len(um) - 10} more", err=True)


def _say_run(rec, out, what: str, *, limited: bool, leaderboard: str | None, no_leaderboard: bool) -> None:
    """A finished run's summary (evaluate's and merge's): what it scored, its flavour where not
    the protocol's, the metric table and where it is; then its leaderboard row, except for a
    run on part of the data (--limit) with no board named, or with --no-leaderboard."""
    from hazebench.leaderboard import board_for, leaderboard_row, update_leaderboard

    click.echo(f"{rec['model']['name']} on {run_record.scored_on(rec)}: {what}")
    if not run_record.in_own_flavour(rec):
        from hazebench.metrics import FLAVOURS

        click.echo(f"image metrics in flavour {rec['flavour']}: {FLAVOURS[rec['flavour']].reproduces}")
    click.echo(_summary_table(rec))
    click.echo(f"per-tuple results and run record: {out}")
    if no_leaderboard or (limited and leaderboard is None):
        return
    board = Path(leaderboard) if leaderboard else board_for(rec)
    update_leaderboard(board, leaderboard_row(rec))
    click.echo(f"leaderboard: {board} and {board.with_suffix('.parquet')}")


@main.command("compare-flavours")
@click.option("--model", "model_spec", required=True, metavar="SPEC", help="As for evaluate.")
@click.option("--data", required=True, type=click.Path(file_okay=False, path_type=str),
              help="A generated dataset, or a folder of published pairs with --layout.")
@click.option("--layout", type=click.Choice(sorted(PAIR_LAYOUTS)), help="As for evaluate: published pairs.")
@click.option("--split", default="test", show_default=True)
@click.option("--weights", type=click.Path(path_type=str), help="Weights file for the model.")
@click.option("--limit", type=click.IntRange(min=1), help="Only the first N tuples.")
@click.option("--set", "sets", multiple=True, metavar="NAME=VALUE", help="One of the model's own parameters.")
@click.option("--batch-size", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--flavour", "flavours", multiple=True, metavar="NAME",
              help="Only these flavours (repeatable) [default: all of them]; the protocol's own is always shown.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=str), help="Write the table as CSV here too.")
def compare_flavours(model_spec, data, layout, split, weights, limit, sets, batch_size, flavours, out) -> None:
    """One model's SSIM and PSNR in every tool's convention, from one run of the model.

    Runs the model once over the split (as evaluate, writing no results and no leaderboard row),
    scores every prediction in each image-metric flavour (docs/metrics.md) and prints, per
    flavour, the mean dehazed SSIM and PSNR (and transmission SSIM) with the difference from the
    protocol's own flavour, then the spread: lowest and highest, beside the run's 95% interval.

    \b
      hazebench compare-flavours --model dcp --data demo
      hazebench compare-flavours --model aodnet --data demo --limit 40 --out flavours.csv
    """
    from hazebench.flavours import compare_flavours as run_compare
    from hazebench.flavours import format_comparison, write_csv
    from hazebench.models import parse_model_params
    from hazebench.progress import Progress

    params = parse_model_params(model_spec, sets)
    bar = Progress(f"compare-flavours {model_spec}", "tuples")
    with _interruptible("nothing was written", bar):
        cmp = run_compare(model_spec, data, flavours=list(flavours) or None, split=split, weights=weights,
                          limit=limit, params=params, batch_size=batch_size, layout=layout, on_progress=bar.update)
    bar.close()
    rec = cmp.record
    if not cmp.metrics:
        raise click.ClickException(f"model {rec['model']['name']!r} predicts neither a dehazed image nor a "
                                   "transmission: no image metric to compare")
    on = (f"{rec['dataset']['set']} ({rec['dataset']['layout']} layout)" if layout
          else f"{rec['protocol']['name']} v{rec['protocol']['version']} / {split}")
    click.echo(f"{rec['model']['name']} on {on}: {rec['dataset']['tuples_scored']} {'pairs' if layout else 'tuples'}, "
               f"every metric in {len(cmp.table)} flavours (the protocol's: {cmp.default})")
    click.echo(format_comparison(cmp))
    if out:
        click.echo(f"table: {write_csv(cmp, out)}")


@main.command()
@click.argument("folders", nargs=-1, required=True, type=click.Path(file_okay=False, path_type=str))
@click.option("--out", type=click.Path(file_okay=False, path_type=str),
              help="With several folders (one per job): the dataset or results folder to make from them.")
@click.option("--workers", type=click.IntRange(min=1), default=min(4, os.cpu_count() or 1), show_default=True,
              help="Threads reading a dataset's files to check them.")
@click.option("--leaderboard", type=click.Path(dir_okay=False, path_type=str),
              help="Results: the leaderboard CSV to update [default: leaderboards/PROTOCOL.csv].")
@click.option("--no-leaderboard", is_flag=True, help="Results: do not touch any leaderboard.")
def merge(folders, out, workers, leaderboard, no_leaderboard) -> None:
    """Join the work of jobs K of N (generate or evaluate --shard K/N) into what one run makes.

    FOLDERS is the folder every job wrote into, or one folder per job with --out. For a
    dataset, every shard must be there and intact (all its files are read), and the dataset
    is then byte for byte a one-machine run's; for an evaluation, every part must be there,
    and the results (and their leaderboard row, as evaluate adds it) are the run's.

    \b
      hazebench merge big-haze                          # the jobs shared one folder
      hazebench merge part1 part2 part3 --out big-haze  # each job had its own
      hazebench merge results/dcp-big                   # evaluate --shard K/N's parts
    """
    from hazebench.results import holds_parts

    paths = [Path(f) for f in folders]
    has_parts = [holds_parts(p) for p in paths]
    if any(has_parts):
        if not all(has_parts):
            odd = next(p for p, h in zip(paths, has_parts) if not h)
            raise click.UsageError(f"{odd} holds no parts of an evaluation, unlike {paths[has_parts.index(True)]}")
        _merge_results(paths, out, leaderboard, no_leaderboard)
        return
    from hazebench.merge import merge as merge_dataset
    from hazebench.progress import Progress

    bar = Progress("merge", "shards")
    try:
        summary = merge_dataset(paths, out, workers=workers, on_progress=bar.update)
    finally:
        bar.close()
    click.echo(f"{summary.out} {'was already' if summary.already_complete else 'is now'} a complete dataset: "
               f"{summary.tuples} tuples from {summary.frames} frames"
               + (f", {len(summary.skipped)} bad frames skipped" if summary.skipped else ""))


def _merge_results(paths, out, leaderboard, no_leaderboard) -> None:
    from hazebench.results import merge_results

    merged = merge_results(paths, out)
    rec = merged.record
    _say_run(rec, merged.out, f"{rec['dataset']['tuples_scored']} tuples from {len(rec['jobs'])} jobs",
             limited=merged.limit is not None, leaderboard=leaderboard, no_leaderboard=no_leaderboard)


@main.group(cls=_Group)
def leaderboard() -> None:
    """Show leaderboards."""


@leaderboard.command("show")
@click.argument("protocol", required=False)
@click.option("--file", "path", type=click.Path(dir_okay=False, path_type=str),
              help="A leaderboard CSV [default: leaderboards/PROTOCOL.csv].")
@click.option("--sort", metavar="METRIC", help="Sort by this metric (best first).")
@click.option("--markdown", is_flag=True, help="As a Markdown table.")
@click.option("--with-paper", is_flag=True,
              help="Append the paper's reported rows (its protocol's, on NYU), to read other protocols' rows against.")
def leaderboard_show(protocol, path, sort, markdown, with_paper) -> None:
    """The leaderboard of PROTOCOL (default: the paper's protocol, the one with published
    numbers): reported rows beside measured ones."""
    import pandas as pd

    from hazebench.leaderboard import default_path, format_table, paper_protocol, read_leaderboard, reported_rows

    board = Path(path) if path else default_path(protocol or paper_protocol())
    df = read_leaderboard(board)
    if with_paper and not (df["source"] == "reported").any():
        df = pd.concat([df, pd.DataFrame(reported_rows(paper_protocol()))], ignore_index=True)
    click.echo(format_table(df, sort=sort, markdown=markdown))


@leaderboard.command("init")
@click.argument("protocol", required=False)
@click.option("--file", "path", type=click.Path(dir_okay=False, path_type=str),
              help="A leaderboard CSV [default: leaderboards/PROTOCOL.csv].")
def leaderboard_init(protocol, path) -> None:
    """Create PROTOCOL's leaderboard (default: the paper's protocol) with the paper's reported
    rows (or add missing ones)."""
    from hazebench.leaderboard import default_path, init_leaderboard, paper_protocol, read_leaderboard, reported_rows
    from hazebench.protocol import load_protocol

    p = load_protocol(protocol or paper_protocol())
    board = init_leaderboard(Path(path) if path else default_path(p.name), p.name, p.version)
    n = len(reported_rows(p.name, p.version))
    click.echo(f"{board}: {len(read_leaderboard(board))} rows ({n} reported by the paper for this protocol)")


@main.command()
@click.argument("results_a", type=click.Path(file_okay=False, path_type=str))
@click.argument("results_b", type=click.Path(file_okay=False, path_type=str))
def compare(results_a, results_b) -> None:
    """Paired comparison of two evaluations on the same tuples: mean of A - B per metric with a
    95% bootstrap interval (an interval that excludes 0 says which is better on these images)."""
    from hazebench.harness import compare as run_compare

    rows = run_compare(results_a, results_b)
    a, b = rows[0]["model_a"], rows[0]["model_b"]
    click.echo(f"A = {a} ({results_a}), B = {b} ({results_b}), {rows[0]['paired_tuples']} paired tuples")
    click.echo(f"{'metric':<20} {'mean A-B':>10}  {'95% CI':<23} {'n':>6}  {'verdict'}")
    for r in rows:
        ci = f"[{r['ci_low']:.4f}, {r['ci_high']:.4f}]"
        click.echo(f"{r['metric']:<20} {r['mean_a_minus_b']:10.4f}  {ci:<23} {r['n']:>6}  {r['verdict']}")


# -- pictures -------------------------------------------------------------------------------


@main.command()
@click.argument("results", nargs=-1, required=True, type=click.Path(file_okay=False, exists=True, path_type=str))
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=str), help="The grid PNG.")
@click.option("--kind", type=click.Choice(["dehazed", "transmission", "depth"]), default="dehazed", show_default=True)
@click.option("--tuples", "ids", metavar="ID,ID", help="Rows by tuple id.")
@click.option("--random", type=click.IntRange(min=1), help="N rows at random (with --seed).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--best-worst", is_flag=True, help="Each model's best and worst tuple.")
def show(results, out, kind, ids, random, seed, best_worst) -> None:
    """A comparison grid (like the paper's Figs. 3 and 5) from evaluation results folders:
    rows of tuples, columns hazy input / each model / ground truth."""
    from hazebench.report import comparison_grid

    path = comparison_grid(results, out, kind=kind, ids=ids.split(",") if ids else None, random=random, seed=seed,
                           best_worst=best_worst)
    click.echo(f"grid: {path}")


@main.command()
@click.argument("results", nargs=-1, required=True, type=click.Path(file_okay=False, exists=True, path_type=str))
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=str),
              help="PNG path (an SVG beside it).")
@click.option("--metric", default="ssim_dehazed", show_default=True)
@click.option("--bins", type=click.IntRange(min=2), default=6, show_default=True)
@click.option("--against", "parameter", metavar="NAME",
              help="Plot the metric against this model parameter (set with --set) across the runs: a sweep.")
def plot(results, out, metric, bins, parameter) -> None:
    """A metric against beta (haze density) and airlight, one line per model with its 95%
    band; or with --against NAME against a model parameter over runs (needs the plots extra:
    matplotlib).

    \b
      hazebench plot results/dcp_rooms_test_omega* --against omega --out omega.png
    """
    from hazebench.harness import METRICS
    from hazebench.report import haze_density_plot, parameter_plot

    if metric not in METRICS:
        raise click.UsageError(f"unknown metric {metric!r}; valid: {', '.join(METRICS)}")
    try:
        if parameter:
            paths = parameter_plot(results, out, parameter=parameter, metric=metric)
        else:
            paths = haze_density_plot(results, out, metric=metric, bins=bins)
    except ImportError as exc:
        raise click.UsageError(str(exc)) from None
    click.echo("plot: " + ", ".join(map(str, paths)))


@main.command()
@click.option("--out", default="hazebench-demo", show_default=True, type=click.Path(file_okay=False, path_type=str))
@click.option("--limit", type=click.IntRange(min=1), help="Only the first N test frames (quick look).")
def demo(out, limit) -> None:
    """The whole tool in one command: generate the built-in rooms test split, evaluate every
    model that needs no download or training, write a leaderboard, a comparison grid and a
    haze-density plot into OUT, and print the table and the paths."""
    from hazebench.demo import run_demo
    from hazebench.leaderboard import format_table, read_leaderboard

    bar = _StageProgress("demo: ", "tuples")
    try:
        result = run_demo(out, limit=limit, on_progress=bar.update)
    finally:
        bar.close()
    click.echo(format_table(read_leaderboard(result.leaderboard), sort="ssim_dehazed"))
    click.echo(f"leaderboard: {result.leaderboard} (and .parquet); grids: {', '.join(map(str, result.grids))}")
    if result.plot_error:
        click.echo(f"(no plot: {result.plot_error})")
    else:
        click.echo("plot: " + ", ".join(map(str, result.plots)))


class _StageProgress:
    """One progress bar per stage of a staged ``on_progress(stage, done, total)``: a new stage
    closes the last one's bar."""

    def __init__(self, prefix: str, unit: str):
        self.prefix, self.unit = prefix, unit
        self.stage, self.bar = None, None

    def update(self, stage: str, done: int, total: int) -> None:
        from hazebench.progress import Progress

        if stage != self.stage:
            self.close()
            self.stage, self.bar = stage, Progress(self.prefix + stage, self.unit)
        self.bar.update(done, total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.stage, self.bar = None, None


# -- realism --------------------------------------------------------------------------------


@main.command()
@click.option("--source", "source_kind", type=click.Choice(FRAME_SOURCES),
              help="Where the frames come from [default: rooms, or nyu with --nyu, folder with --folder].")
@click.option("--protocol", "protocol_name", metavar="NAME|PATH",
              help="Whose haze and scoring [default: the source's own (hazebench protocols list)].")
@_source_files
@click.option("--limit", type=click.IntRange(min=1), default=40, show_default=True, help="Frames to measure.")
@click.option("--start", type=click.IntRange(min=0), metavar="INDEX",
              help="First frame (0-based) [default: the protocol's test split where it indexes this source, else 0].")
@click.option("--reference", "reference_dir", type=click.Path(file_okay=False, path_type=str), metavar="DIR",
              help="The real frames (a shared/data folder) [default: $HAZEBENCH_SHARED_DATA, else ../shared/data].")
@click.option("--draws", type=click.IntRange(min=1), default=10, show_default=True,
              help="Haze draws per frame with dense depth, the same for both sets.")
@click.option("--out", default="realism", show_default=True, type=click.Path(file_okay=False, path_type=str),
              help="Folder for realism.json and realism.png.")
@click.option("--per-frame", is_flag=True, help="Also list every frame's statistics.")
def realism(source_kind, protocol_name, nyu, folder, depth_scale, depth_suffix, pattern, limit, start, reference_dir,
            draws, out, per_frame) -> None:
    """How much a source's clear frames look like real indoor photographs, as haze sees them:
    local contrast, gradients, brightness, saturation, dark channel, depth layout and the SSIM
    of the hazy input, side by side with the real frames of the shared data folder
    (docs/realism.md). Prints the table; writes realism.json and realism.png into --out.

    \b
      hazebench realism                                   # the built-in rooms' test frames
      hazebench realism --source folder --folder my-rgbd --depth-scale 1000
      hazebench realism --nyu nyu_depth_v2_labeled.mat --reference ../shared/data
    """
    from hazebench.progress import Progress
    from hazebench.realism import format_frames, format_table, run_realism
    from hazebench.sources import protocol_and_source

    protocol, source = protocol_and_source(protocol_name, source_kind, strict=False, nyu=nyu, folder=folder,
                                           depth_scale=depth_scale, depth_suffix=depth_suffix, pattern=pattern)
    bar = Progress(f"realism {source.kind}", "frames")
    try:
        with _interruptible("nothing was written", bar):
            run = run_realism(protocol, source, out, reference=reference_dir, start=start, limit=limit, draws=draws,
                              on_progress=bar.update)
    finally:
        source.close()
    bar.close()
    click.echo(f"{len(run.frames)} frames of the {source.kind} source ({run.chosen}: {run.frames[0]}.."
               f"{run.frames[-1]}) against {run.reference}")
    click.echo(format_table(run.report))
    if per_frame:
        click.echo()
        click.echo(format_frames(run.report))
    if run.no_picture:
        click.echo(f"(no picture: {run.no_picture})")
    click.echo("wrote " + ", ".join(map(str, run.written)))


# -- the paper's experiments ----------------------------------------------------------------

_PATIENCE_HELP = ("The stopping rule: end a training once this many epochs in a row have not bettered the validation "
                  "value --select keeps [default: every epoch].")


class _ExperimentCommand(click.Command):
    """``hazebench experiment``: the experiments and their own options are those the modules of
    the ``hazebench.experiments`` group declare (:func:`hazebench.experiments.experiments`),
    read when the command is parsed or its help shown, so the CLI names no table and no model."""

    def get_params(self, ctx: click.Context) -> list[click.Parameter]:
        from hazebench.experiments import experiment_options, experiments

        own = getattr(self, "_own", None)
        if own is None:
            own = self._own = list(self.params)
        own[0].type = click.Choice(list(experiments()))
        declared = experiment_options()
        clash = sorted({o.name for o in declared} & {p.name for p in own})
        if clash:
            raise click.UsageError("an experiments module declares options the command has already: "
                                   + ", ".join(clash))
        self.params = own + [_task_option(o) for o in declared]
        return super().get_params(ctx)


@main.command(cls=_ExperimentCommand)
@click.argument("name")
@click.option("--data", required=True, type=click.Path(file_okay=False, path_type=str), help="A generated dataset.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=str),
              help="Folder: runs/, results/, NAME.csv (and .parquet), NAME.md.")
@click.option("--epochs", type=click.IntRange(min=1), help="Every training's epochs [default: each paper's].")
@click.option("--size", type=(int, int), metavar="H W", help="Training size [default: each paper's].")
@click.option("--batch-size", type=click.IntRange(min=1))
@click.option("--lr", type=float)
@click.option("--limit", type=click.IntRange(min=1), help="At most N training tuples.")
@click.option("--patience", type=click.IntRange(min=1), help=_PATIENCE_HELP + " --epochs is then the cap.")
@click.option("--paper", "paper_preset", is_flag=True,
              help="The paper's networks and schedule: the experiments' paper options (--variant paper) at 512 x 512 "
                   "with the training loop's defaults (Adam 1e-4, batch 4, 100 epochs; with CUDA, mixed precision); "
                   "any schedule option given still applies, e.g. --epochs 1 for a check.")
@click.option("--no-real-frames", is_flag=True, help="Do not score the models on the real NYU frames as well.")
@click.option("--seeds", type=click.IntRange(1, 100), default=1, show_default=True,
              help="Train every entry under training seeds 0..N-1; the table reports the mean, the seeds' spread and "
                   "whether adjacent rows differ in every seed.")
def experiment(name, data, out, paper_preset, no_real_frames, seeds, epochs, size, batch_size, lr, limit, patience,
               **options) -> None:
    """One of the paper's tables, trained, scored and tabulated beside the paper's numbers.

    \b
      hazebench experiment table3 --data demo --out exp3 --variant small --epochs 4 --size 128 128
      hazebench experiment table3 --data mini --out exp3 --variant small --seeds 3
    table3: the ablation (no decoder D / no consistency loss / all); table4: dehazing (dcp,
    aodnet, joint); table5: depth (rgbdepth, joint). Run the same command again to continue.
    """
    from hazebench.experiments import experiment_paper_options, run_experiment

    schedule = {"epochs": epochs, "size": tuple(size) if size else None, "batch_size": batch_size, "lr": lr,
                "limit": limit, "patience": patience}
    overrides = {k: v for k, v in schedule.items() if v is not None}
    if paper_preset:
        ctx, preset = click.get_current_context(), experiment_paper_options()
        for k, v in preset.items():
            if ctx.get_parameter_source(k) == click.core.ParameterSource.COMMANDLINE and options[k] != v:
                flag = "--" + k.replace("_", "-")
                raise click.UsageError(f"--paper trains the paper's networks: leave out {flag} {options[k]}")
        options.update(preset)
        overrides.setdefault("size", (512, 512))
    with _interruptible("run the same command again to continue"):
        run_experiment(name, data, out, train_overrides=overrides, seeds=seeds,
                       real_frames=None if no_real_frames else "", options=options, on_message=click.echo)


# -- dehaze ---------------------------------------------------------------------------------


@main.command()
@click.argument("photos", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True, path_type=str))
@click.option("--model", "model_spec", required=True, metavar="SPEC", help="As for evaluate.")
@click.option("--weights", type=click.Path(path_type=str), help="Weights file for the model.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=str), help="Folder for the results.")
@click.option("--max-side", type=click.IntRange(min=32), default=1024, show_default=True,
              help="Larger photos are scaled down for the model and the results scaled back up.")
@_MODEL_PARAMS
def dehaze(photos, model_spec, weights, out, max_side, sets) -> None:
    """Run a model on your own hazy photographs (any size).

    Writes NAME_dehazed.png, and where the model predicts them NAME_transmission.png (grey)
    and NAME_depth.png (colour map; NAME_depth.npy holds the values).
    """
    from hazebench.inference import dehaze_photos
    from hazebench.models import load_model, parse_model_params
    from hazebench.progress import Progress

    model = load_model(model_spec, weights=weights, params=parse_model_params(model_spec, sets))
    bar = Progress(f"dehaze {model.name}", "photos")
    try:
        dehaze_photos(model, photos, out, max_side=max_side, on_progress=bar.update)
    finally:
        bar.close()
    click.echo(f"{len(photos)} photo(s) -> {out}")


# -- train ----------------------------------------------------------------------------------


class _TrainGroup(_Group):
    """``hazebench train NAME`` for every registered model that declares a training task: its
    command is made from the task's declared facts (``hazebench.train.Task``) when asked for,
    so the CLI names no network, and torch is imported then and not for the rest of the CLI."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        from hazebench.models import trainable_models

        return sorted({*trainable_models(), *super().list_commands(ctx)})

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The commands, and the networks that cannot be loaded here with why (no torch, say)."""
        from hazebench.models import trainable_models

        rows = [(n, c.get_short_help_str(formatter.width - 14)) for n, c in sorted(self.commands.items())]
        for name, why in trainable_models().items():
            if not why:
                try:  # one plug-in whose task cannot be made must not hide the others
                    rows.append((name, self.get_command(ctx, name).get_short_help_str(formatter.width - 14)))
                    continue
                except Exception as exc:  # noqa: BLE001 - said in its row
                    why = f"{type(exc).__name__}: {exc}"
            rows.append((name, "(cannot load here: " + why.split("failed to load: ")[-1] + ")"))
        with formatter.section("Commands"):
            formatter.write_dl(sorted(rows))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        own = super().get_command(ctx, name)
        if own is not None:
            return own
        from hazebench.models import ModelError, registered_models, registered_task

        if name not in registered_models():
            return None
        try:
            task = registered_task(name)  # first: without torch it says what to install
        except ModelError as exc:
            raise click.UsageError(str(exc)) from None
        return _train_command(name, task)


@main.group(cls=_TrainGroup)
def train() -> None:
    """Train hazebench's networks (needs the nets extra: torch)."""


def _train_command(name: str, task_cls) -> click.Command:
    """``hazebench train NAME``: the training loop's options, defaulting to the schedule the
    task declares (``TrainConfig.for_task``), then the task's own options and, where it
    declares a paper preset, ``--paper``."""
    from hazebench.train import TrainConfig, task_from_options

    own = [_task_option(o) for o in getattr(task_cls, "options", ())]
    params = _train_options(TrainConfig.for_task(task_cls), getattr(task_cls, "size_multiple", 1)) + own
    if hasattr(task_cls, "paper_preset"):
        params.append(click.Option(["--paper", "paper_preset"], is_flag=True, help=getattr(task_cls, "paper_help", "")))

    def run(paper_preset: bool = False, **values) -> None:
        ctx = click.get_current_context()
        task_values = {p.name: values.pop(p.name) for p in own}
        if paper_preset:
            given = {k: v for k, v in ctx.params.items() if k != "paper_preset"
                     and ctx.get_parameter_source(k) == click.core.ParameterSource.COMMANDLINE}
            try:
                values.update(task_cls.paper_preset(given, values["data"]))
            except ValueError as exc:
                raise click.UsageError(str(exc)) from None
        multiple = getattr(task_cls, "size_multiple", 1)
        if any(v % multiple for v in values["size"]):
            raise click.UsageError(f"--size must be multiples of {multiple}, got {' '.join(map(str, values['size']))}")
        _run_training(task_from_options(task_cls, task_values), **values)

    paragraphs = [" ".join(p.split()) for p in (task_cls.__doc__ or f"Train {name}.").split("\n\n")]
    return click.Command(name, params=params, callback=run, help="\n\n".join(paragraphs),
                         short_help=paragraphs[0].rstrip("."))


def _task_option(option) -> click.Option:
    """A task's declared option (``hazebench.train.TaskOption``) as a click option."""
    flag = "--" + option.name.replace("_", "-")
    if option.flag:
        return click.Option([flag], is_flag=True, help=option.help)
    if option.choices:
        kind = click.Choice(list(option.choices))
    elif option.path:
        kind = click.Path(dir_okay=False, path_type=str)
    else:
        kind = str
    return click.Option([flag], type=kind, default=option.default, show_default=option.default is not None,
                        metavar=option.metavar, help=option.help)


def _train_options(cfg, size_multiple: int = 1) -> list[click.Option]:
    """The training loop's options, with ``cfg``'s values (a TrainConfig) as defaults."""
    from hazebench.train import VAL_METRICS

    return [
        click.Option(["--data"], required=True, type=click.Path(file_okay=False, path_type=str),
                     help="A generated dataset."),
        click.Option(["--out"], required=True, type=click.Path(file_okay=False, path_type=str),
                     help="Run folder: last.pt, best.pt, log.csv."),
        click.Option(["--epochs"], type=click.IntRange(min=1), default=cfg.epochs, show_default=True),
        click.Option(["--batch-size"], type=click.IntRange(min=1), default=cfg.batch_size, show_default=True),
        click.Option(["--lr"], type=float, default=cfg.lr, show_default=True),
        click.Option(["--weight-decay"], type=float, default=cfg.weight_decay, show_default=True),
        click.Option(["--lr-step"], type=click.IntRange(min=1), default=cfg.lr_step, show_default=True,
                     help="Epochs between learning-rate decays."),
        click.Option(["--lr-gamma"], type=float, default=cfg.lr_gamma, show_default=True),
        click.Option(["--optimizer"], type=click.Choice(["adam", "sgd"]), default=cfg.optimizer, show_default=True),
        click.Option(["--momentum"], type=float, default=cfg.momentum, show_default=True, help="SGD's momentum."),
        click.Option(["--size"], type=(int, int), default=cfg.size, show_default=True, metavar="H W",
                     help="Training size" + (f" (multiples of {size_multiple})." if size_multiple > 1 else ".")),
        click.Option(["--no-augment"], is_flag=True, help="Turn the paper's augmentations off."),
        click.Option(["--online"], is_flag=True,
                     help="Fresh haze every epoch, made on the fly (on --device) from the split's frames with the "
                          "dataset's protocol; validation keeps the stored tuples."),
        click.Option(["--limit"], type=click.IntRange(min=1), default=cfg.limit, help="At most N training tuples."),
        click.Option(["--val-fraction"], type=click.FloatRange(0, 0.5), default=cfg.val_fraction, show_default=True,
                     help="Last frames of the train split held out to pick best.pt (0: train on all, best = last)."),
        click.Option(["--seed"], type=int, default=cfg.seed, show_default=True),
        click.Option(["--select"], type=click.Choice(["val_total", "last", *(f"val_{m}" for m in VAL_METRICS)]),
                     default=cfg.select, show_default=True,
                     help="Which epoch best.pt keeps: the lowest validation loss, the last, or the best validation "
                          "score of a metric (scored as evaluate does)."),
        click.Option(["--patience"], type=click.IntRange(min=1), help=_PATIENCE_HELP),
        click.Option(["--device"], type=click.Choice(["auto", "cpu", "cuda"]), default=cfg.device, show_default=True),
        click.Option(["--resume"], is_flag=True, help="Continue the run in --out exactly where it stopped."),
    ]


def _run_training(task, *, data, out, no_augment, resume, size, **schedule) -> None:
    from hazebench.progress import Progress
    from hazebench.train import TrainConfig, selection_rule, stopped_early
    from hazebench.train import train as run_train

    cfg = TrainConfig(size=tuple(size), augment=not no_augment, **schedule)
    epochs = cfg.epochs
    bars: dict[str, Progress] = {}
    short = dict(getattr(task, "term_labels", None) or {})  # the task's own labels of its loss terms

    def on_step(epoch, step, n, terms):
        bar = bars.setdefault("current", Progress("epoch", "steps"))
        parts = " ".join(f"{short[k]} {terms[k]:.3g}" for k in short if k in terms)
        bar.label = f"epoch {epoch}/{epochs} loss {terms['total']:.4f} ({parts})"
        bar.update(step, n)

    def on_epoch(row):
        bar = bars.pop("current", None)
        if bar:
            bar.close()
        if int(os.environ.get("RANK", "0")) != 0:
            return
        terms = ", ".join(f"{k} {row[k]:.4f}" for k in short if k in row)
        click.echo(f"epoch {row['epoch']}/{epochs}: total {row['total']:.4f} (val {row['val_total']:.4f}); {terms}; "
                   f"{row['seconds']:.1f} s")

    def kept() -> str:
        if (Path(out) / "last.pt").exists():
            return f"the last complete epoch is in {out}/last.pt: --resume continues"
        return "the first epoch had not ended: nothing was saved"

    with _interruptible(kept):
        state = run_train(task, data, out, cfg, resume=resume, on_step=on_step, on_epoch=on_epoch)
    if int(os.environ.get("RANK", "0")) == 0:  # under torchrun, the one process that writes says so
        if stopped_early(state["history"], cfg) and len(state["history"]) < cfg.epochs:
            click.echo(f"stopped after epoch {len(state['history'])} of {cfg.epochs}: {cfg.patience} epochs without "
                       f"a better {cfg.select}")
        click.echo(f"done: {out}/best.pt ({selection_rule(cfg)}), {out}/last.pt, {out}/log.csv")


@train.command("export")
@click.argument("checkpoint", type=click.Path(dir_okay=False, path_type=str))
@click.argument("dest", type=click.Path(dir_okay=False, path_type=str))
@click.option("--note", default="", help="A line saying what the weights are for.")
def train_export(checkpoint, dest, note) -> None:
    """Weights only (no optimiser state), with their provenance: for shipping or sharing."""
    from hazebench.train import export_weights

    info = export_weights(checkpoint, dest, note=note)
    click.echo(f"{dest}: {Path(dest).stat().st_size} bytes; trained on {info['protocol']} "
               f"(data {info['dataset_fingerprint'][:12]}), {info['epochs']} epochs")


if __name__ == "__main__":  # pragma: no cover
    main()
