"""Scoring models: models, evaluate, compare-flavours, merge, dehaze."""

from __future__ import annotations

import os
from pathlib import Path

import click

from hazebench.cli._base import MODEL_PARAMS, Group, interruptible, main, say_run, say_unmatched
from hazebench.depth_options import ALIGN_HELP, CROP_HELP, DEPTH_ALIGNMENTS, DEPTH_CROPS, DepthOptions
from hazebench.pairs import LAYOUTS as PAIR_LAYOUTS

# -- models, evaluate, leaderboards -----------------------------------------------------------


@main.group(cls=Group)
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
@MODEL_PARAMS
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
    with interruptible("nothing was written", bar):
        result = run_evaluate(model_spec, data, split=split, weights=weights, limit=limit, out=out, flavour=flavour,
                              batch_size=batch_size, on_progress=bar.update, params=params, shard=job,
                              layout=layout, set_name=set_name, depth=depth)
    bar.close()
    if job:
        click.echo(result.job_summary(job))
        return
    rec = result.record
    say_unmatched(rec, data, result.out)
    scaling = rec["model"]["depth_scaling"]
    say_run(rec, result.out, f"{rec['dataset']['tuples_scored']} {'pairs' if layout else 'tuples'}, "
             f"{1e3 * rec['seconds_per_image']:.1f} ms per image" + (f", depth scaling: {scaling}" if scaling else "")
             + (f" ({depth.describe()})" if scaling and depth.describe() else ""),
             limited=limit is not None, leaderboard=leaderboard, no_leaderboard=no_leaderboard)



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
    with interruptible("nothing was written", bar):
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
    say_run(rec, merged.out, f"{rec['dataset']['tuples_scored']} tuples from {len(rec['jobs'])} jobs",
             limited=merged.limit is not None, leaderboard=leaderboard, no_leaderboard=no_leaderboard)



# -- dehaze ---------------------------------------------------------------------------------


@main.command()
@click.argument("photos", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True, path_type=str))
@click.option("--model", "model_spec", required=True, metavar="SPEC", help="As for evaluate.")
@click.option("--weights", type=click.Path(path_type=str), help="Weights file for the model.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=str), help="Folder for the results.")
@click.option("--max-side", type=click.IntRange(min=32), default=1024, show_default=True,
              help="Larger photos are scaled down for the model and the results scaled back up.")
@MODEL_PARAMS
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


