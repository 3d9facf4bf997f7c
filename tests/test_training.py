"""The shared training loop (hazebench/train.py) on every network it trains.

What each network's task adds (its loss, its outputs, its checkpoints at inference) is tested
in that network's own file; here is what the loop must do for all of them alike.
"""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from hazebench.baselines.aodnet import AODNetTask  # noqa: E402
from hazebench.baselines.joint.model import JointTask  # noqa: E402
from hazebench.baselines.rgbdepth import RGBDepthTask  # noqa: E402
from hazebench.train import TrainConfig, train  # noqa: E402

# The smallest runs that still overfit four tuples clearly (measured on 2 cores, seed 0, loss of
# the last epoch over the first): joint 0.21 after 5 epochs, rgbdepth 0.29 after 5, aodnet 0.12
# after 10. The networks' input must be a multiple of 32 (joint, rgbdepth): 32 x 32 is the least.
# rgbdepth's 11.7 M parameters make each epoch's two checkpoints the cost, so it takes few epochs
# at a high rate.
OVERFIT = {
    "joint-small": (lambda: JointTask("small"), dict(epochs=5, batch_size=2, lr=2e-3)),
    "rgbdepth-resnet18-deconv3": (lambda: RGBDepthTask("resnet18", "deconv3"), dict(epochs=5, batch_size=4, lr=1e-2)),
    "aodnet": (AODNetTask, dict(epochs=10, batch_size=2, lr=1e-2)),
}


# the same loop with the two bigger networks: in the full suite only (about 9 s and 6 s)
SLOW = {"rgbdepth-resnet18-deconv3", "joint-small"}  # aodnet keeps the quick loop honest


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in sorted(OVERFIT)])
def test_a_few_steps_overfit_four_tuples(name, train_data, tmp_path):
    """Without augmentation or validation, a few epochs over the same four tuples must more
    than halve the mean training loss of the first epoch."""
    make_task, kw = OVERFIT[name]
    cfg = TrainConfig(size=(32, 32), augment=False, limit=4, val_fraction=0, lr_step=1000, **kw)
    state = train(make_task(), train_data, tmp_path / "run", cfg)
    totals = [r["total"] for r in state["history"]]
    assert len(totals) == cfg.epochs and all(math.isfinite(t) for t in totals), totals
    assert totals[-1] < 0.5 * totals[0], totals


def test_validation_scores_each_epoch_as_evaluate_does_and_best_follows_select(train_data, tmp_path):
    """Issue 24, part 3: the log holds validation scores (the harness's own scoring of the held-
    out frames), and best.pt is the epoch of the best score of the chosen metric, in its
    direction (AOD-Net: dehazed SSIM and PSNR; higher is better)."""
    import pandas as pd

    from hazebench.inference import load_checkpoint
    from hazebench.train import best_epoch

    cfg = TrainConfig(size=(32, 32), augment=False, epochs=4, batch_size=2, lr=5e-2, val_fraction=0.5,
                      select="val_ssim_dehazed")
    state = train(AODNetTask(), train_data, tmp_path / "run", cfg)
    log = pd.read_csv(tmp_path / "run" / "log.csv")
    assert {"val_total", "val_ssim_dehazed", "val_psnr_dehazed"} <= set(log.columns)
    assert "val_depth_rmse" not in log.columns  # AOD-Net predicts no depth
    assert log.val_ssim_dehazed.between(0, 1).all() and log.val_ssim_dehazed.nunique() > 1
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["epoch"] + 1 == best_epoch(log, "val_ssim_dehazed")
    assert best["best"] == pytest.approx(log.val_ssim_dehazed.max())
    assert state["epoch"] + 1 == 4
    last_cfg = TrainConfig(size=(32, 32), augment=False, epochs=1, val_fraction=0.5, select="last")
    train(AODNetTask(), train_data, tmp_path / "last", last_cfg)
    assert load_checkpoint(tmp_path / "last" / "best.pt")["epoch"] == 0


def test_an_unknown_selection_rule_is_refused(train_data, tmp_path):
    with pytest.raises(ValueError, match=r"select must be val_total, last or one of val_ssim_dehazed"):
        train(AODNetTask(), train_data, tmp_path / "run", TrainConfig(size=(32, 32), epochs=1, select="val_x"))
    assert not (tmp_path / "run").exists()


def test_the_stopping_rule_counts_epochs_without_a_better_value_in_the_metrics_direction():
    """Issue 24, part 3: patience P ends a run once the P latest epochs have not bettered the
    value ``select`` keeps, read in that metric's own direction."""
    from hazebench.train import stopped_early

    ssim = [{"val_ssim_dehazed": v} for v in (0.80, 0.85, 0.84, 0.85)]  # the best, 0.85, at epoch 2
    assert not stopped_early(ssim, TrainConfig(select="val_ssim_dehazed", patience=3))
    assert stopped_early(ssim, TrainConfig(select="val_ssim_dehazed", patience=2))  # 0.85 again is no better
    rmse = [{"val_depth_rmse": v} for v in (0.9, 0.5, 0.6)]  # lower is better
    assert stopped_early(rmse, TrainConfig(select="val_depth_rmse", patience=1))
    assert not stopped_early(rmse, TrainConfig(select="val_depth_rmse", patience=2))
    assert not stopped_early(rmse, TrainConfig(select="val_depth_rmse"))  # no patience: every epoch
    assert not stopped_early([{"val_total": math.nan}] * 5, TrainConfig(patience=1))  # nothing scored yet


def test_a_run_that_has_met_its_stopping_rule_stays_stopped_when_resumed(train_data, tmp_path):
    """The rule is read from the saved history, so a resumed run that had already stopped
    trains no further epoch, whatever --epochs now says; bad patience is refused first."""
    from hazebench.inference import load_checkpoint

    run = tmp_path / "run"
    cfg = TrainConfig(size=(32, 32), augment=False, epochs=2, batch_size=2, lr=1e-2, val_fraction=0.5,
                      select="val_ssim_dehazed")
    train(AODNetTask(), train_data, run, cfg)
    state = load_checkpoint(run / "last.pt")
    state["history"][0]["val_ssim_dehazed"] = 0.99  # epoch 1 the best: one epoch since without better
    torch.save(state, run / "last.pt")
    more = TrainConfig(**{**cfg.as_dict(), "size": (32, 32), "epochs": 6, "patience": 1})
    assert len(train(AODNetTask(), train_data, run, more, resume=True)["history"]) == 2
    with pytest.raises(ValueError, match="patience stops on the validation value"):
        train(AODNetTask(), train_data, tmp_path / "x", TrainConfig(size=(32, 32), val_fraction=0, patience=2))
    with pytest.raises(ValueError, match="patience must be a whole number"):
        train(AODNetTask(), train_data, tmp_path / "x", TrainConfig(size=(32, 32), patience=0))


def test_a_resumed_run_names_the_settings_that_differ(train_data, tmp_path):
    from hazebench.inference import load_checkpoint
    from hazebench.train import other_configuration

    cfg = TrainConfig(size=(32, 32), augment=False, epochs=1, batch_size=2, val_fraction=0.5)
    train(AODNetTask(), train_data, tmp_path / "run", cfg)
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert other_configuration(state, AODNetTask(), cfg) == []
    assert other_configuration(state, AODNetTask(), TrainConfig(**{**cfg.as_dict(), "size": (32, 32), "epochs": 9,
                                                                   "patience": 3})) == []
    assert other_configuration(state, AODNetTask(), TrainConfig(**{**cfg.as_dict(), "size": (32, 32), "lr": 1.0,
                                                                   "select": "last"})) == ["lr", "select"]
    with pytest.raises(ValueError, match=r"another configuration \(lr differ\)"):
        train(AODNetTask(), train_data, tmp_path / "run", TrainConfig(**{**cfg.as_dict(), "size": (32, 32), "lr": 1.0}),
              resume=True)
