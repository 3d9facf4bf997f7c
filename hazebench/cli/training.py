"""Training: the paper's experiments and ``train NAME`` for every declared training task."""

from __future__ import annotations

import os
from pathlib import Path

import click

from hazebench.cli._base import PATIENCE_HELP, Group, interruptible, main, task_option

# -- the paper's experiments ----------------------------------------------------------------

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
        self.params = own + [task_option(o) for o in declared]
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
@click.option("--patience", type=click.IntRange(min=1), help=PATIENCE_HELP + " --epochs is then the cap.")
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
    with interruptible("run the same command again to continue"):
        run_experiment(name, data, out, train_overrides=overrides, seeds=seeds,
                       real_frames=None if no_real_frames else "", options=options, on_message=click.echo)



# -- train ----------------------------------------------------------------------------------


class _TrainGroup(Group):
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

    own = [task_option(o) for o in getattr(task_cls, "options", ())]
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
        click.Option(["--patience"], type=click.IntRange(min=1), help=PATIENCE_HELP),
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

    with interruptible(kept):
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


