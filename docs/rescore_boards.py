"""Score a committed leaderboard's measured rows again with today's code and say, row by row,
whether every number is the same to the bit: the check that a refactor moved no number.

    python docs/rescore_boards.py rooms rooms-realistic [--work DIR] [--models dcp,cap]

For each board ``leaderboards/NAME.parquet`` it generates the protocol's split that the rows
scored (into ``--work``, kept between runs), evaluates each measured row's model with its
parameters and the weights it names (shipped weights by their place in the package), writes
the rows to a board of its own in ``--work`` and compares every metric, interval, count and
fingerprint with the committed row. Rows made with weights outside the package, published
pairs and rows of another flavour or depth option are listed as not re-scored. Exit status 1
when any row differs. A board of the built-in rooms takes minutes on two cores (the joint
network's rows most of them).

The networks run on one thread (``OMP_NUM_THREADS=1`` unless set): float32 convolutions sum
in an order that depends on the thread count, so the shipped boards' network rows, scored on
one thread, differ from a two-thread run in the ninth decimal (measured: AOD-Net's dehazed
SSIM 0.885385999570 on one thread, 0.885386001035 on two).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before torch is imported: see the docstring
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hazebench import leaderboard  # noqa: E402
from hazebench.metrics.records import METRICS  # noqa: E402

# what must be the same to the bit, besides every metric's value, interval and count
IDENTITY = ("dataset_fingerprint", "protocol_sha256", "weights_sha256", "n_tuples")


def _compared(new, old) -> list[str]:
    cols = [c for m in METRICS for c in (m, f"{m}_ci_low", f"{m}_ci_high", f"{m}_n")] + list(IDENTITY)
    return [c for c in cols if not ((_missing(new[c]) and _missing(old[c])) or new[c] == old[c])]


def _missing(v) -> bool:
    return v is None or v != v or v == ""


def _weights(row) -> str | None:
    name = row["weights"]
    if _missing(name):
        return None
    prefix = "hazebench.baselines/"
    if not str(name).startswith(prefix):
        raise LookupError(f"weights {name} are not shipped with hazebench")
    from hazebench import baselines

    return str(Path(baselines.__file__).resolve().parent / str(name)[len(prefix):])


def rescore(name: str, work: Path, models=None) -> int:
    """Re-score board ``name`` (only the rows of ``models``, if given) into ``work``; the
    number of rows that differ."""
    from hazebench.generate import generate
    from hazebench.harness import evaluate
    from hazebench.models import parse_model_params
    from hazebench.protocol import load_protocol
    from hazebench.sources import open_source

    board = leaderboard.read_leaderboard(ROOT / "leaderboards" / f"{name}.csv")
    rows = board[board["source"] == "measured"]
    if models:
        rows = rows[rows["model"].isin(models)]
    if rows.empty:
        print(f"{name}: no measured rows")
        return 0
    differ = 0
    for split in sorted(set(rows["split"])):
        protocol = load_protocol(str(rows["protocol"].iloc[0]))
        data = work / f"{name}-{split}"
        generate(protocol, open_source(protocol), data, splits=[split], resume=True)
        fresh = work / f"{name}.csv"
        for i, row in rows[rows["split"] == split].iterrows():
            label = row["model"] + (f" [{row['model_params']}]" if not _missing(row["model_params"]) else "")
            if not (_missing(row["flavour"]) and row["depth_align"] == "auto" and row["depth_crop"] == "none"
                    and _missing(row["depth_cap"]) and _missing(row["data_set"])):
                print(f"  {label:28s} not re-scored (another flavour, depth option or published pairs)")
                continue
            try:
                weights = _weights(row)
            except LookupError as exc:
                print(f"  {label:28s} not re-scored ({exc})")
                continue
            pairs = [] if _missing(row["model_params"]) else str(row["model_params"]).split(",")
            params = parse_model_params(row["model_spec"], [p.strip() for p in pairs])
            out = work / "results" / f"{name}-{split}-{i}"
            run = evaluate(row["model_spec"], data, split=split, weights=weights, params=params, out=out)
            new = leaderboard.leaderboard_row(run.record)
            leaderboard.update_leaderboard(fresh, new)
            diff = _compared(new, row)
            print(f"  {label:28s} " + ("identical to the bit" if not diff else f"DIFFERS in {', '.join(diff)}"))
            differ += bool(diff)
    return differ


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("boards", nargs="+", help="Board names (leaderboards/NAME.csv).")
    ap.add_argument("--work", type=Path, help="Folder for the data and results [default: a temporary one].")
    ap.add_argument("--models", help="Comma-separated: only these rows' models.")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="hazebench-rescore-"))
    (work / "results").mkdir(parents=True, exist_ok=True)
    differ = 0
    for name in args.boards:
        print(f"{name}:")
        differ += rescore(name, work, args.models.split(",") if args.models else None)
    print(f"{differ} row(s) differ" if differ else "every re-scored row is identical to the bit")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
