"""Time the dark channel prior against the adrishyam package, and the harness around it.

    pip install adrishyam        # the PyPI DCP to compare with (not a hazebench dependency)
    python benchmarks/baselines.py [--repeat 15] [--tuples 80] [--rounds 3]

1. DCP on 640 x 480 frames (the built-in rooms, hazed): hazebench's ``dark_channel_prior``
   against adrishyam's in-memory functions (dark channel, airlight, transmission, its guided
   filter, recovery) with the same parameters (15 x 15 patch, omega 0.95, top 0.1 %, t0 0.1,
   eps 1e-4, and a 121-pixel guided-filter window: adrishyam's ``radius`` is the window size,
   ours the half-width 60), in the same run; both in float32.
2. ``hazebench evaluate --model dcp`` on a freshly generated ``rooms`` test split, overlapped
   (the default) and sequential (``HAZEBENCH_SEQUENTIAL=1``, the harness before issue 27)
   in alternating rounds: tuples per second, the model's own time per image, what the
   harness adds on top (reading, resizing, checking, scoring; wall time less the model's) as
   a percentage of the model's time, and the ratio of the two modes; then every overlapped
   round's share with the host's CPU steal during it (``/proc/stat``: time the hypervisor gave
   this machine's CPUs to others, which stalls one stage while the other waits for it), and
   the harness's and DCP's CPU time per tuple in one sequential run on one thread: the work
   itself (the process's CPU time, writing the results included, less DCP's own).
3. With ``--networks N`` (needs torch): ``evaluate`` of AOD-Net and the joint network, each
   with its shipped weights, on the first N tuples with ``--batch-size 4``, after one untimed
   evaluation, overlapped and sequential in alternating order: the batched inference path.
4. Where the harness's time goes, step by step on one tuple, next to DCP's own time at the
   input size. The harness scores in a thread beside the model (``harness._scorer``), and
   the model's thread scores a waiting tuple itself where it would wait for that thread
   (``harness._Pending``), so on 2 cores the harness's cost on top of the model is about
   half the two's work together less the model's: at most the model's where the harness's
   steps take at most three times as long as the model. Run with ``HAZEBENCH_SEQUENTIAL=1``
   to time the sequential harness in the same way. The SSIM
   of a 512 x 512 colour image alone (five 11 x 11 Gaussian filterings, OpenCV) costs about
   as much as DCP. These steps run warm on one tuple; in a run each tuple's arrays are new,
   and the process's CPU time per tuple is larger than their sum.
5. What the GIL costs the two threads (``--gil-rounds``, 0 to skip): the SSIM of a 512 x 512
   colour image called over and over, alone, beside DCP running in a thread of the same
   process, and beside DCP running in a process of its own, in turn in every round; the SSIM's
   wall and CPU time per call and DCP's time per call. Each thread gives up the GIL for every
   OpenCV or NumPy call and must win it back after; a thread that waits for it does not run,
   so its wall time exceeds its CPU time, and the other thread's calls wait the same way.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from _timing import cpu_ticks, median_ms, steal_share

from hazebench import physics
from hazebench.baselines.dcp import dark_channel_prior
from hazebench.generate import generate
from hazebench.harness import evaluate
from hazebench.protocol import load_protocol
from hazebench.sources import open_source
from hazebench.sources.rooms import render_room


def adrishyam_dcp(img):
    from adrishyam import dehaze as a

    dark = a.get_dark_channel(img, 15)
    airlight = a.estimate_atmospheric_light(img, dark, 0.001)
    t = a.estimate_transmission(img, airlight, dark, 0.95)
    t = a.guided_filter_simple(img, t, radius=121, eps=1e-4)  # its "radius" is the window size
    return a.dehaze(img, t, airlight, 0.1)


def steps(data: Path, repeat: int) -> None:
    """Median milliseconds of each harness step on tuple 0 of the test split."""
    from hazebench import open_dataset
    from hazebench.contract import check_prediction
    from hazebench.metrics import depth_metrics, median_scale_factor, psnr, ssim
    from hazebench.models import load_model
    from hazebench.scoring import resize, unit_at

    ds = open_dataset(data)
    scoring = ds.protocol.scoring
    split = ds["test"]
    size, method = scoring.input_size, scoring.image_resize
    sample = split[0]
    hazy = unit_at(sample.hazy, size, method)
    model = load_model("dcp")
    pred = check_prediction("dcp", sample.tuple_id, model.predict(hazy), size)
    clear = unit_at(sample.clear, size, method)
    t_true = unit_at(sample.transmission, size, scoring.map_resize)
    depth = resize(pred.depth, sample.depth.shape, scoring.map_resize)  # metres: resized, not clipped
    lo, hi = scoring.depth_range
    rows = [
        ("DCP predict at the input size (the model)", lambda: model.predict(hazy)),
        ("read one tuple (inflate, checksum, t)", lambda: split[1]),
        ("resize the hazy image to the input size", lambda: unit_at(sample.hazy, size, method)),
        ("check the prediction", lambda: check_prediction("dcp", sample.tuple_id, pred, size)),
        ("SSIM, dehazed vs clear (512 x 512 x 3)", lambda: ssim(pred.dehazed, clear, data_range=1.0)),
        ("SSIM, transmission (512 x 512)", lambda: ssim(pred.transmission, t_true, data_range=1.0)),
        ("PSNR, dehazed", lambda: psnr(pred.dehazed, clear, data_range=1.0)),
        ("depth: median scale + metrics (640 x 480)",
         lambda: depth_metrics(depth * median_scale_factor(depth, sample.depth, min_depth=lo, max_depth=hi),
                               sample.depth, min_depth=lo, max_depth=hi)),
    ]
    print()
    print(f"{'one tuple, step by step':<48} {'ms':>8}")
    total = 0.0
    for i, (label, fn) in enumerate(rows):
        ms = median_ms(fn, repeat)
        total += ms if i else 0.0
        print(f"  {label:<46} {ms:8.2f}")
    print(f"  {'harness steps together':<46} {total:8.2f}")


@contextlib.contextmanager
def harness_mode(mode: str):
    """evaluate ``"sequential"`` or ``"overlapped"`` (``HAZEBENCH_SEQUENTIAL``) within the block;
    the variable as it was afterwards."""
    before = os.environ.get("HAZEBENCH_SEQUENTIAL")
    os.environ["HAZEBENCH_SEQUENTIAL"] = "1" if mode == "sequential" else "0"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("HAZEBENCH_SEQUENTIAL")
        else:
            os.environ["HAZEBENCH_SEQUENTIAL"] = before


def work_per_tuple(data: Path, tuples: int) -> None:
    """The harness's and DCP's CPU time per tuple in one sequential evaluation with OpenCV on
    one thread: the work itself, which the host's CPU steal does not blur as it blurs wall
    time. Two cores can hide a harness of at most three times the model's work (the wall time
    is then half of the two together, twice the model's), and only where they overlap fully."""
    import cv2

    from hazebench.models import load_model

    dcp, spent = load_model("dcp"), [0.0]
    predict = dcp.predict

    def timed(hazy):  # DCP's own CPU time, as the process's is taken below
        t = time.thread_time()
        try:
            return predict(hazy)
        finally:
            spent[0] += time.thread_time() - t

    dcp.predict = timed
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        shutil.rmtree(data.parent / "results", ignore_errors=True)
        t0 = time.process_time()
        with harness_mode("sequential"):
            n = len(evaluate("dcp", data, out=data.parent / "results", limit=tuples, model=dcp).tuples)
        cpu = (time.process_time() - t0) / n
    finally:
        cv2.setNumThreads(threads)
    model = spent[0] / n
    ratio = (cpu - model) / model
    # fully overlapped, this work would take half its sum: the harness adding (ratio - 1) / 2 of DCP's time
    print(f"  work per tuple (sequential, OpenCV on one thread, CPU time): harness {1e3 * (cpu - model):.1f} ms, "
          f"DCP {1e3 * model:.1f} ms: {ratio:.2f}x (two cores hide at most 3x; fully overlapped, the harness "
          f"would add {(ratio - 1) / 2:.2f} of DCP's time)")


def _frame():
    """The 640 x 480 frame every part of this script times on: a rendered room, clear and hazed
    (float64 in [0, 1])."""
    rgb, depth = render_room(99, 0)
    clear = rgb / 255.0
    hazy, _ = physics.synthesize_haze(clear, depth, airlight=0.85, beta=1.0)
    return clear, hazy


def _dcp_input():
    """The frame's clear and hazy images at 512 x 512 (float32, resized as the rooms protocol
    resizes them: DCP's input in the harness, and its truth), after five DCP calls on the
    640 x 480 float64 hazy frame: the warm state of this script's process, in whichever
    process calls it."""
    from hazebench.scoring import unit_at

    clear, hazy = _frame()
    for _ in range(5):
        dark_channel_prior(hazy)
    return tuple(unit_at(a.astype(np.float32), (512, 512), "bilinear") for a in (clear, hazy))


def _dcp_loop(running, stop, out, hazy=None) -> None:
    """DCP on ``hazy`` [default: :func:`_dcp_input`'s, made here] over and over while
    ``running`` is set, until ``stop``; its milliseconds per call of each running spell go to
    ``out`` (a queue)."""
    import cv2

    cv2.setNumThreads(1)
    if hazy is None:
        hazy = _dcp_input()[1]
    while not stop.is_set():
        if not running.wait(0.05):
            continue
        n, t0 = 0, time.perf_counter()
        while running.is_set():
            dark_channel_prior(hazy)
            n += 1
        out.put(1e3 * (time.perf_counter() - t0) / max(n, 1))


def gil(rounds: int, seconds: float = 1.5) -> None:
    """The SSIM of a 512 x 512 colour image over and over for ``seconds``: alone, beside DCP
    running in a thread of this process, and beside DCP running in a process of its own, the
    three in turn in every round; its wall and CPU time per call (the wall time above the CPU
    time is time the thread did not run: waiting for the GIL, or the host's steal) and DCP's
    time per call. The harness's scorer thread and the model's thread are such a pair."""
    import multiprocessing
    import queue
    import threading

    import cv2

    from hazebench.metrics import ssim

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as the overlapped harness runs
    clear, hazy = _dcp_input()
    dehazed = dark_channel_prior(hazy).dehazed  # the harness's pair: DCP's dehazed image and the clear one

    def ssim_spell() -> tuple[float, float]:
        n, t0, c0 = 0, time.perf_counter(), time.thread_time()
        while time.perf_counter() - t0 < seconds:
            ssim(dehazed, clear, data_range=1.0)
            n += 1
        return 1e3 * (time.perf_counter() - t0) / n, 1e3 * (time.thread_time() - c0) / n

    ctx = multiprocessing.get_context("spawn")
    p_running, p_stop, p_out = ctx.Event(), ctx.Event(), ctx.Queue()
    other = ctx.Process(target=_dcp_loop, args=(p_running, p_stop, p_out), daemon=True)
    other.start()
    t_running, t_stop, t_out = threading.Event(), threading.Event(), queue.Queue()
    beside = threading.Thread(target=_dcp_loop, args=(t_running, t_stop, t_out, hazy), daemon=True)
    beside.start()
    time.sleep(3.0)  # the process's imports and warm-up
    ticks = cpu_ticks()
    rows: dict[str, list[tuple[float, float, float]]] = {"alone": [], "thread": [], "process": []}
    try:
        for _ in range(rounds):
            wall, cpu = ssim_spell()
            rows["alone"].append((wall, cpu, math.nan))
            for name, running, out in (("thread", t_running, t_out), ("process", p_running, p_out)):
                running.set()
                time.sleep(0.2)  # DCP under way
                wall, cpu = ssim_spell()
                running.clear()
                rows[name].append((wall, cpu, out.get(timeout=60)))
    finally:
        t_stop.set()
        p_stop.set()
        beside.join(timeout=10)
        other.join(timeout=10)
        cv2.setNumThreads(threads)
    print()
    print(f"what the GIL costs: SSIM of a 512 x 512 colour image for {seconds:g} s at a time, {rounds} rounds "
          "of the three in turn (medians; wall above CPU time is time the thread waited):")
    labels = {"alone": "alone", "thread": "beside DCP in a thread", "process": "beside DCP in another process"}
    for name, rs in rows.items():
        wall, cpu, dcp = (statistics.median(v) for v in zip(*rs))
        also = "" if name == "alone" else f"; DCP {dcp:5.1f} ms a call"
        print(f"  {labels[name]:<31} SSIM {wall:5.1f} ms a call, CPU {cpu:5.1f} ms{also}")
    stolen = steal_share(ticks, cpu_ticks())
    if stolen is not None:
        print(f"  the host's CPU steal meanwhile: {100 * stolen:.0f} %")


def networks(work: Path, n: int, rounds: int) -> None:
    """AOD-Net and the joint network, shipped weights, batches of 4: one untimed evaluation
    first (torch's import, the first model load), then overlapped and sequential in alternating
    order, so that neither always runs first."""
    print()
    print(f"evaluate of the networks on rooms/test, {n} tuples, --batch-size 4, {rounds} rounds of each "
          "mode alternating (the median round; each includes building the model):")
    for name in ("aodnet", "joint"):
        shutil.rmtree(work / "results", ignore_errors=True)
        evaluate(name, work / "rooms", out=work / "results", limit=4, batch_size=4)  # warm-up, untimed
        runs: dict[str, list[tuple[float, float, float]]] = {"sequential": [], "overlapped": []}
        for r in range(rounds):
            for mode in (("sequential", "overlapped") if r % 2 == 0 else ("overlapped", "sequential")):
                shutil.rmtree(work / "results", ignore_errors=True)
                t0 = time.perf_counter()
                with harness_mode(mode):
                    result = evaluate(name, work / "rooms", out=work / "results", limit=n, batch_size=4)
                runs[mode].append((len(result.tuples) / (time.perf_counter() - t0),
                                   result.record["seconds_per_image"], result.record["harness_seconds_per_image"]))
        rates = {}
        for mode, rs in runs.items():
            rates[mode], model_s, harness_s = sorted(rs)[len(rs) // 2]
            print(f"  {name:<7} {mode:<10} {rates[mode]:6.2f} tuples/s; model {1e3 * model_s:6.1f} ms per image, "
                  f"harness {1e3 * harness_s:5.1f} ms on top")
        print(f"  {name:<7} ratio: overlapped {rates['overlapped'] / rates['sequential']:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--tuples", type=int, default=80, help="tuples to evaluate (the rooms test split has 80)")
    parser.add_argument("--rounds", type=int, default=3, help="evaluations of each mode, alternating")
    parser.add_argument("--networks", type=int, default=0, metavar="N",
                        help="also evaluate aodnet and joint on N tuples, batched, in both modes (0: not)")
    parser.add_argument("--gil-rounds", type=int, default=5, metavar="N",
                        help="rounds of the SSIM alone, beside DCP in a thread and in a process (0: not)")
    args = parser.parse_args()

    _, hazy = _frame()
    ours = median_ms(lambda: dark_channel_prior(hazy), args.repeat)
    print(f"{'DCP on one 640 x 480 frame':<40} {'ms':>8}")
    print(f"{'hazebench dark_channel_prior':<40} {ours:8.2f}")
    try:
        theirs = median_ms(lambda: adrishyam_dcp(hazy), args.repeat)
    except ImportError:
        print("adrishyam is not installed (pip install adrishyam): no comparison")
    else:
        print(f"{'adrishyam (in-memory functions)':<40} {theirs:8.2f}")
        print(f"ratio: hazebench {theirs / ours:.1f}x faster")

    work = Path(tempfile.mkdtemp(prefix="hazebench-bench-"))
    try:
        proto = load_protocol("rooms")
        generate(proto, open_source(proto), work / "rooms",
                 splits=["test"], workers=2)
        # overlapped (the default) and sequential (HAZEBENCH_SEQUENTIAL=1), alternating, so that a
        # change in the machine's load falls on both
        runs: dict[str, list[tuple[float, float, float, int]]] = {"overlapped": [], "sequential": []}
        steal: list[float | None] = []  # the host's share of each overlapped round's CPU time
        for _ in range(args.rounds):
            for mode in runs:
                shutil.rmtree(work / "results", ignore_errors=True)
                ticks = cpu_ticks()
                t0 = time.perf_counter()
                with harness_mode(mode):
                    result = evaluate("dcp", work / "rooms", out=work / "results", limit=args.tuples)
                wall = time.perf_counter() - t0
                if mode == "overlapped":
                    steal.append(steal_share(ticks, cpu_ticks()))
                n = len(result.tuples)
                runs[mode].append((n / wall, result.record["seconds_per_image"],
                                   result.record["harness_seconds_per_image"], n))
        print()
        print(f"evaluate --model dcp on rooms/test, {args.rounds} rounds of each mode alternating "
              f"(the median round of each):")
        best = {}
        for mode, rs in runs.items():
            rate, model_s, harness_s, n = sorted(rs)[len(rs) // 2]
            best[mode] = rate
            print(f"  {mode:<10} {n} tuples, {rate:5.1f} tuples/s; model {1e3 * model_s:5.1f} ms per image, "
                  f"harness {1e3 * harness_s:5.1f} ms on top ({100 * harness_s / model_s:.0f} % of the model's)")
        print(f"  ratio: overlapped {best['overlapped'] / best['sequential']:.2f}x the sequential harness")
        rounds = sorted((h / m, st) for (_, m, h, _), st in zip(runs["overlapped"], steal))
        shares = [x for x, _ in rounds]
        print(f"  overlapped harness / model, every round: {', '.join(f'{x:.2f}' for x in shares)} "
              f"(median {shares[len(shares) // 2]:.2f}; the issue asks for at most 1)")
        if all(st is not None for _, st in rounds):
            # a hypervisor that takes CPU time away slows one stage while the other waits for it
            print(f"  the host's CPU steal in those rounds: {', '.join(f'{100 * st:.0f} %' for _, st in rounds)} "
                  "(/proc/stat; the shares compare only where it is near 0)")
        work_per_tuple(work / "rooms", args.tuples)
        if args.networks:
            networks(work, args.networks, args.rounds)
        steps(work / "rooms", args.repeat)
        if args.gil_rounds:
            gil(args.gil_rounds)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
