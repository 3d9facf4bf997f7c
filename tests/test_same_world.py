"""The same world on every machine: the rooms, the generated datasets, the haze of the real NYU
frames and the classical baselines' scores do not depend on which SIMD paths the CPU offers.

A subprocess plays another machine (:func:`tests.support.other_machine_env`: OpenCV's
optimisations off, NumPy at its baseline, glibc's libm without AVX, AVX2, FMA or AVX-512,
libjpeg-turbo's SIMD off, OpenBLAS on SSE3 kernels), a second one a machine like this one
without AVX-512 (the x86-64-v3 machine on which rooms v2 rendered other colours), and
``tests/machine_probe.py`` reports what each makes; every byte must match this process's run.
On rooms v2 the frames, the texture atlas, both datasets' fingerprints and DCP's airlight all
differed (and DCP's dehazed SSIM moved by up to 0.026).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.support import REPO, other_machine_env
from tests.test_sources import RENDERER_3_PIXELS

# DCP's and CAP's dehazed SSIM across the environments: their guided and box filters are
# OpenCV float32 filters, whose SIMD paths round differently; measured spread 5.4e-8
# (2026-12-20, this test's environments), so 1e-6 leaves a margin of 20
TOL_PRIOR_SSIM = 1e-6
# the sum of a float64 transmission map over 307,200 pixels: exp differs in the last bit
TOL_T_SUM_REL = 1e-12


def _probe(tmp_path, name: str, env: dict | None, *extra: str) -> dict:
    out = tmp_path / f"{name}.json"
    res = subprocess.run([sys.executable, "-m", "tests.machine_probe", str(out), *extra], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(out.read_text())


def _compare(ref: dict, other: dict, where: str) -> list[str]:
    """Every difference between two probes, as lines (the environment's own description aside)."""
    problems = []

    def walk(a, b, path):
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                walk(a.get(k), b.get(k), f"{path}/{k}")
        elif path.endswith("/ssim"):
            if abs(a - b) > TOL_PRIOR_SSIM:
                problems.append(f"{where}{path}: {a!r} here, {b!r} there")
        elif path.endswith("/t_sum"):
            if abs(a - b) > TOL_T_SUM_REL * abs(a):
                problems.append(f"{where}{path}: {a!r} here, {b!r} there")
        elif a != b:
            problems.append(f"{where}{path}: {str(a)[:20]} here, {str(b)[:20]} there")

    walk({k: v for k, v in ref.items() if k != "environment"}, {k: v for k, v in other.items() if k != "environment"},
         "")
    return problems


@pytest.mark.slow
def test_another_machine_makes_the_same_world(tmp_path):
    here = _probe(tmp_path, "here", None)
    without_simd = _probe(tmp_path, "without-simd", other_machine_env(), "--opencv-unoptimised")
    v3 = _probe(tmp_path, "x86-64-v3", other_machine_env(profile="x86-64-v3"))
    # the environments were what they claim: OpenCV and NumPy ran without their SIMD paths
    assert not without_simd["environment"]["opencv_optimised"]
    assert "X86_V3" not in without_simd["environment"]["numpy_features"]  # (NumPy names its targets so)
    assert "X86_V4" not in v3["environment"]["numpy_features"] and "X86_V3" in v3["environment"]["numpy_features"]
    problems = _compare(here, without_simd, "no SIMD") + _compare(here, v3, "x86-64-v3")
    assert not problems, "\n".join(problems)
    # and the frames are the pinned ones, there too
    for (seed, index, size), (rgb, depth) in RENDERER_3_PIXELS.items():
        got = without_simd["rooms"][f"{seed}/{index}/{size[0]}x{size[1]}"]
        assert (got[0][:16], got[1][:16]) == (rgb, depth)
