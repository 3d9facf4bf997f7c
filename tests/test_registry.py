"""The model registry and model specs: built-in names, entry points, module:attr and file.py:attr."""

from __future__ import annotations

import re

import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.models import ModelError, load_model, registered_models


def test_registry_holds_the_baselines():
    assert {"hazy", "dcp", "cap"} <= set(registered_models())
    assert load_model("dcp").name == "dcp"


def test_unknown_model_lists_and_suggests():
    """The nearest name is suggested, and every registered model is listed, in sorted order."""
    from hazebench.models import registered_models

    with pytest.raises(ModelError, match=r"unknown model 'dpc'; did you mean 'dcp'\? Registered models: ") as err:
        load_model("dpc")
    listed = str(err.value).split("Registered models: ")[1].split(" (or name")[0].split(", ")
    assert listed == sorted(registered_models()) and {"cap", "dcp", "hazy"} <= set(listed)


def test_module_attr_and_file_specs(tmp_path):
    assert load_model("hazebench.baselines.identity:Hazy").name == "hazy"
    f = tmp_path / "mine.py"
    f.write_text(
        "from hazebench.models import Prediction\n"
        "class M:\n    name = 'm'\n    def __init__(self, weights=None):\n        self.weights = weights\n"
        "    def predict(self, hazy):\n        return Prediction(dehazed=hazy)\n"
        "def make():\n    return M()\n"
        "instance = M()\n"
        "not_a_model = 3\n"
    )
    assert load_model(f"{f}:M").name == "m"
    assert load_model(f"{f}:make").name == "m"
    assert load_model(f"{f}:instance").name == "m"
    assert load_model(f"{f}:M", weights="w.pt").weights == "w.pt"
    with pytest.raises(ModelError, match=r"has no predict\(hazy\) method"):
        load_model(f"{f}:not_a_model")
    with pytest.raises(ModelError, match=r"is an instance without load_weights\(\)"):
        load_model(f"{f}:instance", weights="w.pt")
    with pytest.raises(ModelError, match=r"has no attribute 'nope'"):
        load_model(f"{f}:nope")
    with pytest.raises(ModelError, match=r"model file not found"):
        load_model(f"{tmp_path / 'none.py'}:M")
    with pytest.raises(ModelError, match=r"takes no weights"):
        load_model("hazebench.baselines.identity:Hazy", weights="w.pt")


def test_a_third_party_entry_point_is_registered(tmp_path, monkeypatch):
    """A package that declares a model in the hazebench.models group shows up by name."""
    site = tmp_path / "site"
    dist = site / "thirdparty_model-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thirdparty-model\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[hazebench.models]\nthirdparty = thirdparty_model:Model\n")
    (site / "thirdparty_model.py").write_text(
        "from hazebench.models import Prediction\n"
        "class Model:\n    name = 'thirdparty'\n    outputs = ('dehazed',)\n"
        "    def predict(self, hazy):\n        return Prediction(dehazed=hazy)\n"
    )
    monkeypatch.syspath_prepend(str(site))
    assert "thirdparty" in registered_models()
    assert load_model("thirdparty").name == "thirdparty"
    result = CliRunner().invoke(main, ["models", "list"])
    assert re.search(r"thirdparty\s+dehazed", result.output)

