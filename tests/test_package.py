"""The installed package: console script, version, and no torch for the core."""

from __future__ import annotations

import subprocess
import sys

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


def test_core_and_cli_import_without_torch():
    """With torch made unimportable, the core and the CLI still import and work."""
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import numpy as np\n"
        "import hazebench.metrics, hazebench.physics, hazebench.cli\n"
        "x = np.random.default_rng(0).random((32, 32))\n"
        "assert hazebench.metrics.ssim(x, x, data_range=1.0) == 1.0\n"
        "assert 'torch' not in {m.split('.')[0] for m in sys.modules if sys.modules[m] is not None}\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_models_list_without_torch_says_what_to_install():
    """The torch models are listed, with the install that enables them, when torch is absent."""
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "from click.testing import CliRunner\n"
        "from hazebench.cli import main\n"
        "out = CliRunner().invoke(main, ['models', 'list']).output\n"
        "assert 'dcp ' in out and \"needs torch: pip install 'hazebench[nets]'\" in out, out\n"
        "r = CliRunner().invoke(main, ['evaluate', '--model', 'joint', '--data', 'x'])\n"
        "assert r.exit_code == 2, r.output\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
