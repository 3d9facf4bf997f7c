"""The installed package: console script, version, and no torch for the core."""

from __future__ import annotations

import subprocess
import sys

import pytest
from click.testing import CliRunner

import hazebench
from hazebench.cli import main


def test_version_option():
    result = CliRunner().invoke(main, ["--version"])
    assert result.exit_code == 0
    assert result.output.strip() == f"hazebench, version {hazebench.__version__}"


def test_help_option():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    assert "scattering model" in result.output


def test_console_script_is_installed():
    """`hazebench` on PATH next to this interpreter (pip install put it there)."""
    from pathlib import Path

    script = Path(sys.executable).with_name("hazebench")
    assert script.exists(), f"console script missing at {script}: is the package installed (pip install -e .)?"
    out = subprocess.run([str(script), "--version"], capture_output=True, text=True, check=True)
    assert hazebench.__version__ in out.stdout


# What each way in imports, each in a fresh interpreter (issue 25, part 6: one test for what were
# five): the CLI alone loads no OpenCV, h5py, ISA-L, torch or pandas (they tripled its start-up
# when imported for two lists); without torch the core and the CLI work and the networks say what
# to install; the models import no training loop.
_IMPORT_COSTS = {
    "the CLI starts light": (
        "import sys, hazebench.cli\n"
        "heavy = {'cv2', 'h5py', 'deflate', 'torch', 'pandas'} & {m.split('.')[0] for m in sys.modules}\n"
        "assert not heavy, heavy\n"),
    "no torch": (
        "import sys; sys.modules['torch'] = None\n"
        "import numpy as np\n"
        "import hazebench.metrics, hazebench.physics\n"
        "from click.testing import CliRunner\n"
        "from hazebench.cli import main\n"
        "x = np.random.default_rng(0).random((32, 32))\n"
        "assert hazebench.metrics.ssim(x, x, data_range=1.0) == 1.0\n"
        "out = CliRunner().invoke(main, ['models', 'list']).output\n"
        "assert 'dcp ' in out and \"needs torch: pip install 'hazebench[nets]'\" in out, out\n"
        "r = CliRunner().invoke(main, ['evaluate', '--model', 'joint', '--data', 'x'])\n"
        "assert r.exit_code == 2, r.output\n"
        "r = CliRunner().invoke(main, ['train', '--help'])\n"
        "assert r.exit_code == 0 and 'rgbdepth' in r.output, r.output\n"
        "r = CliRunner().invoke(main, ['train', 'rgbdepth', '--help'])\n"
        "assert r.exit_code == 2 and \"needs torch: pip install 'hazebench[nets]'\" in r.output, r.output\n"
        "assert 'Traceback' not in r.output\n"
        "assert 'torch' not in {m.split('.')[0] for m in sys.modules if sys.modules[m] is not None}\n"),
    # scipy is not a dependency of the default install (it comes with the test extra)
    "no scipy": (
        "import sys; sys.modules['scipy'] = None\n"
        "import numpy as np\n"
        "import hazebench.cli, hazebench.demo, hazebench.generate, hazebench.harness, hazebench.report\n"
        "from hazebench import fetch, sources\n"
        "from hazebench.fill import fill_depth, sky_mask\n"
        "d = np.ones((8, 8)); d[0] = 0; d[1, 3] = 0; d[5, 5] = 0\n"
        "assert sky_mask(d).sum() == 9 and fill_depth(np.zeros((8, 8, 3), np.uint8), d).min() > 0\n"),
    "the models without the training loop": (
        "import sys, importlib.util\n"
        "if importlib.util.find_spec('torch') is None: sys.exit(0)\n"
        "from hazebench.models import load_model\n"
        "import hazebench.baselines.joint.model, hazebench.baselines.rgbdepth\n"
        "load_model('aodnet')\n"
        "assert 'hazebench.train' not in sys.modules, sorted(m for m in sys.modules if m.startswith('hazebench'))\n"),
}


def test_what_each_way_in_imports():
    for what, code in _IMPORT_COSTS.items():
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert done.returncode == 0, f"{what}: {done.stderr}"


def _copy_checkout(dest):
    """The code of this repository (not its data) copied to ``dest``: a second clone."""
    import shutil
    from pathlib import Path

    repo = Path(hazebench.__file__).resolve().parents[1]
    for name in ("hazebench", "protocols", "baselines"):
        shutil.copytree(repo / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pt"))


def test_a_second_clone_imports_only_its_own_code(tmp_path):
    """With hazebench installed (editable) from one clone, code run from another clone must
    get that clone's protocols and baselines too, not the installed clone's."""
    _copy_checkout(tmp_path)
    marker = "name = 'marker'\n"
    (tmp_path / "protocols" / "marker.toml").write_text(marker)
    code = (
        "import sys; sys.path.insert(0, sys.argv[1])\n"
        "from pathlib import Path\n"
        "import hazebench, hazebench.baselines.dcp, hazebench.baselines.joint, hazebench.protocol\n"
        "root = Path(sys.argv[1]).resolve()\n"
        "for m in (hazebench, hazebench.baselines.dcp, hazebench.baselines.joint):\n"
        "    assert Path(m.__file__).resolve().is_relative_to(root), m.__file__\n"
        "assert hazebench.protocol.PROTOCOL_DIR.resolve() == root / 'protocols', hazebench.protocol.PROTOCOL_DIR\n"
        "assert (hazebench.protocol.PROTOCOL_DIR / 'marker.toml').exists()\n"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, cwd=tmp_path)


def test_a_source_checkout_imports_without_an_install(tmp_path):
    """A checkout on sys.path, with no install's finder at all, imports the protocols and the
    baselines from its own top-level folders."""
    _copy_checkout(tmp_path)
    code = (
        "import sys\n"
        "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in type(f).__module__.lower()]\n"
        "sys.path_hooks[:] = [h for h in sys.path_hooks if 'editable' not in getattr(h, '__module__', '').lower()]\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "import hazebench.protocol, hazebench.baselines.cap\n"
        "assert hazebench.protocol.load_protocol('lee2020').name == 'lee2020'\n"
        "assert hazebench.baselines.cap.__file__.startswith(sys.argv[1])\n"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, cwd=tmp_path)


def test_every_subpackage_is_in_the_wheel():
    """A wheel holds only the packages pyproject.toml lists (an editable install finds the
    rest), so every package folder of the repository must be listed, under the name it
    installs as."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    conf = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapped = {v: k for k, v in conf.get("package-dir", {}).items()}
    found = set()
    for top in ("hazebench", "protocols", "baselines"):
        for init in (root / top).rglob("__init__.py"):
            folder = init.parent.relative_to(root).as_posix()
            if "__pycache__" not in folder:
                found.add(mapped.get(folder, folder.replace("/", ".")))
    missing = sorted(found - set(conf["packages"]))
    assert not missing, f"missing from [tool.setuptools] packages: {missing}"


def test_the_code_passes_the_linter():
    """ruff with the configuration in pyproject.toml, over the package, the baselines, the tests
    and the benchmarks (the test extra installs it)."""
    import importlib.util
    from pathlib import Path

    import pytest

    if importlib.util.find_spec("ruff") is None:
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    repo = Path(hazebench.__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "hazebench", "baselines", "tests",
                          "benchmarks"], capture_output=True, text=True, cwd=repo)
    assert out.returncode == 0, out.stdout + out.stderr


def test_citations_point_inside_the_repository():
    """Comments and docs cite docs/references.md for outside facts, never a file beside the
    repository that a clone does not have."""
    from pathlib import Path

    repo = Path(hazebench.__file__).resolve().parents[1]
    outside = "REFERENCE" + ".md"  # spelt in two pieces so that this file does not cite it
    files = [p for d in ("hazebench", "baselines", "tests", "benchmarks", "docs", "protocols")
             for p in (repo / d).rglob("*") if p.suffix in (".py", ".md", ".toml")] + [repo / "README.md"]
    citing = [str(p.relative_to(repo)) for p in files if outside in p.read_text(errors="replace")]
    assert not citing, citing


def test_ctrl_c_in_any_command_closes_its_bars_says_what_was_kept_and_exits_130(capsys):
    """One handler for every long command (generate, fetch, evaluate, compare, realism,
    experiment, train): the message may depend on what exists when Ctrl-C comes."""
    from hazebench.cli._base import interruptible

    class Bar:
        closed = 0

        def close(self):
            Bar.closed += 1

    with pytest.raises(SystemExit) as stop, interruptible(lambda: "shards are kept", Bar(), Bar()):
        raise KeyboardInterrupt
    assert stop.value.code == 130 and Bar.closed == 2
    assert capsys.readouterr().err == "hazebench: interrupted; shards are kept\n"
    with interruptible("not reached", Bar()):
        pass
    assert Bar.closed == 2  # on the normal path the command closes its bars itself
