"""Weights files that are not what they should be, and models whose constructor fails: one line
naming the file (or the model spec) and what is wrong, never torch's advice to load with
``weights_only=False``, and never code run from a file."""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path

import pytest
from click.testing import CliRunner

torch = pytest.importorskip("torch")

from hazebench.baselines.joint.model import JointTask  # noqa: E402
from hazebench.baselines.joint.network import SMALL, Encoder, JointNet  # noqa: E402
from hazebench.baselines.rgbdepth import ResNetEncoder, RGBDepthNet, RGBDepthTask  # noqa: E402
from hazebench.cli import main  # noqa: E402
from hazebench.inference import CHECKPOINT_FORMAT, load_checkpoint, load_for_inference  # noqa: E402
from hazebench.models import ModelError, load_model  # noqa: E402


def _leave_mark(path):
    """What a hostile checkpoint would run on loading: here it only leaves a file behind."""
    Path(path).write_text("ran")


class _Hostile:
    def __init__(self, mark: Path):
        self.mark = mark

    def __reduce__(self):
        return _leave_mark, (str(self.mark),)


class _Exec:
    def __init__(self, mark: Path):
        self.mark = mark

    def __reduce__(self):
        return exec, (f"open({str(self.mark)!r}, 'w').close()",)


class _Custom:
    """A class of the test's own: weights_only loading refuses it."""


# -- files that are not torch saves ------------------------------------------------------------


def _text(path):
    path.write_text("these are not weights\nbut a note about them\n")


def _zip(path):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("weights/readme.txt", "an archive, but not one torch.save wrote")


def _random(path):
    path.write_bytes(bytes((i * 151 + 89) % 256 for i in range(512)))  # no magic number, not UTF-8


def _empty(path):
    path.write_bytes(b"")


def _cut_short(path):
    torch.save({"w": torch.zeros(64)}, path)
    path.write_bytes(path.read_bytes()[:200])


BAD_FILES = {
    "text": (_text, "it is a text file, not a PyTorch save"),
    "zip": (_zip, "it is a zip archive that is not a torch save"),
    "random": (_random, r"it is not a PyTorch save \(binary data of an unknown kind\)"),
    "empty": (_empty, "it is an empty file"),
    "cut-short": (_cut_short, "it is a cut-short or damaged zip archive"),
}


def _hostile_save(path):
    torch.save({"model": _Hostile(path.with_suffix(".ran"))}, path)


def _hostile_pickle(path):  # a bare pickle, as pickle.dump writes it, calling exec
    with open(path, "wb") as f:
        pickle.dump(_Exec(path.with_suffix(".ran")), f, protocol=2)


def _custom_class(path):
    torch.save({"format": CHECKPOINT_FORMAT, "task": {"name": "joint"}, "model": {"x": _Custom()}}, path)


REFUSED = {"hostile-save": (_hostile_save, "_leave_mark"), "hostile-pickle": (_hostile_pickle, "exec"),
           "custom-class": (_custom_class, "_Custom")}


def _one_line_about(message: str, path: Path) -> None:
    assert "\n" not in message.strip() and "Traceback" not in message
    assert str(path) in message
    # torch's advice (re-run with weights_only set to False) is the wrong thing to do with a
    # file that may be hostile
    assert "False" not in message and "weights_only=" not in message


def _readers(name):
    """Each way hazebench reads a weights file, as a function of its path."""
    return {
        "load_checkpoint": load_checkpoint,
        "load_for_inference": lambda p: load_for_inference(p, "joint", "cpu"),
        "joint --weights": lambda p: load_model("joint", weights=str(p)),
        "joint --encoder-weights": lambda p: JointTask("small", encoder_weights=str(p)),
        "rgbdepth --encoder-weights": lambda p: RGBDepthTask("resnet18", "deconv3", encoder_weights=str(p)),
    }[name]


READERS = ["load_checkpoint", "load_for_inference", "joint --weights", "joint --encoder-weights",
           "rgbdepth --encoder-weights"]


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_a_file_that_is_not_a_torch_save_says_what_it_is(tmp_path, kind, reader):
    make, says = BAD_FILES[kind]
    path = tmp_path / "weights.pt"
    make(path)
    with pytest.raises(ModelError, match=says) as err:
        _readers(reader)(path)
    _one_line_about(str(err.value), path)
    assert re.search(rf"{re.escape(str(path))} is not a readable (checkpoint|weights file): ", str(err.value))


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("kind", list(REFUSED))
def test_a_file_holding_objects_is_refused_and_runs_nothing(tmp_path, kind, reader):
    make, names = REFUSED[kind]
    path = tmp_path / "weights.pt"
    make(path)
    with pytest.raises(ModelError, match=rf"it holds objects that weights_only loading refuses \([\w.]*{names}\): "
                                         "hazebench loads only plain tensors and never runs code from a checkpoint"
                       ) as err:
        _readers(reader)(path)
    _one_line_about(str(err.value), path)
    assert not path.with_suffix(".ran").exists()


def test_the_hostile_files_would_run_code_if_loaded_unsafely(tmp_path):
    """A control, passing before the fix as after: loading these files without weights_only
    does run their code, so the test above, that no mark is left, is not true by accident."""
    for make in (_hostile_save, _hostile_pickle):
        path = tmp_path / f"{make.__name__}.pt"
        make(path)
        if make is _hostile_save:
            torch.load(path, weights_only=False)
        else:
            with open(path, "rb") as f:
                pickle.load(f)
        assert path.with_suffix(".ran").exists()


# -- files that load but are not the weights asked for -------------------------------------------


def test_a_plain_state_dict_is_not_a_hazebench_checkpoint(tmp_path):
    path = tmp_path / "densenet.pth"
    torch.save({"conv.weight": torch.zeros(2, 3), "conv.bias": torch.zeros(2)}, path)
    for read in (load_checkpoint, lambda p: load_for_inference(p, "joint", "cpu")):
        with pytest.raises(ModelError, match=r"holds a plain state dict of 2 tensors, not a hazebench checkpoint"):
            read(path)


def _checkpoint(path: Path, task: dict, net: torch.nn.Module, *, shape=(1,), drop: int = 0) -> Path:
    model = {k: torch.zeros(shape) for k in list(net.state_dict())[drop:]}
    torch.save({"format": CHECKPOINT_FORMAT, "task": task, "model": model}, path)
    return path


def test_a_joint_checkpoint_of_wrong_shapes_names_the_model_and_the_file(tmp_path):
    path = _checkpoint(tmp_path / "best.pt", JointTask("small").describe(), JointNet(SMALL))
    fit = r"best\.pt does not fit model 'joint': \d+ tensors of the wrong shape, e\.g\. encoder\.\S+ is \(1,\), needs"
    with pytest.raises(ModelError, match=rf"model 'joint' could not be built: .*{fit}") as err:
        load_model("joint", weights=str(path))
    _one_line_about(str(err.value), path)
    missing = _checkpoint(tmp_path / "missing.pt", JointTask("small").describe(), JointNet(SMALL), drop=3)
    with pytest.raises(ModelError, match=r"missing\.pt does not fit model 'joint': 3 tensors missing, e\.g\. "):
        load_model("joint", weights=str(missing))
    odd = tmp_path / "odd.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "task": {"name": "joint", "config": {"name": "x", "wings": 2}},
                "model": {}}, odd)
    with pytest.raises(ModelError, match=r"odd\.pt holds a 'joint' checkpoint whose network configuration this "
                                         r"version cannot build: TypeError: .*'wings'"):
        load_model("joint", weights=str(odd))


def test_an_rgbdepth_checkpoint_of_wrong_shapes_names_the_model_and_the_file(tmp_path):
    task = RGBDepthTask("resnet18", "deconv3")
    path = _checkpoint(tmp_path / "best.pt", task.describe(), RGBDepthNet("resnet18", "deconv3"))
    with pytest.raises(ModelError, match=r"best\.pt does not fit model 'rgbdepth': \d+ tensors of the wrong shape"):
        load_model("rgbdepth", weights=str(path))


def test_an_aodnet_checkpoint_of_wrong_shapes_names_the_model_and_the_file(tmp_path):
    from baselines.aodnet import AODNet, AODNetTask

    path = _checkpoint(tmp_path / "aod.pt", AODNetTask().describe(), AODNet())
    with pytest.raises(ModelError, match=r"aod\.pt does not fit model 'aodnet': \d+ tensors of the wrong shape"):
        load_model("aodnet", weights=str(path))


def test_encoder_weights_of_wrong_shapes_name_the_network_and_the_file(tmp_path):
    dense = tmp_path / "densenet201.pth"
    torch.save({f"features.{k}": torch.zeros(1) for k in Encoder(SMALL).features.state_dict()}, dense)
    with pytest.raises(ModelError, match=rf"{re.escape(str(dense))} does not fit the small joint network's DenseNet "
                                         r"encoder: DenseNet weight \S+ has shape \(1,\), the encoder needs \("):
        JointTask("small", encoder_weights=str(dense)).build()
    res = tmp_path / "resnet50.pth"
    torch.save({k: torch.zeros(3) for k in list(ResNetEncoder("resnet18").state_dict())[:4]}, res)
    with pytest.raises(ModelError, match=rf"{re.escape(str(res))} does not fit rgbdepth's resnet18 encoder: the "
                                         r"ResNet weights lack \d+ encoder tensors"):
        RGBDepthTask("resnet18", "deconv3", encoder_weights=str(res)).build()
    ckpt = tmp_path / "best.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "task": {"name": "joint"}, "model": {}}, ckpt)
    with pytest.raises(ModelError, match=r"best\.pt holds a dict with keys \['format', 'task', 'model'\], not a "
                                         r"state dict of tensors"):
        JointTask("small", encoder_weights=str(ckpt))


# -- the command line ----------------------------------------------------------------------------


def _cli_one_line(args, path: Path) -> str:
    result = CliRunner().invoke(main, args)
    assert result.exit_code != 0
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), result.exception
    out = result.output.strip()
    assert out.startswith("hazebench: error:"), out
    _one_line_about(out, path)
    return out


@pytest.mark.parametrize("kind", ["text", "zip", "random", "empty", "hostile-save", "hostile-pickle"])
def test_the_cli_says_it_in_one_line(tmp_path, kind):
    make = {**{k: v[0] for k, v in BAD_FILES.items()}, **{k: v[0] for k, v in REFUSED.items()}}[kind]
    path = tmp_path / "weights.pt"
    make(path)
    photo = tmp_path / "photo.png"
    photo.write_bytes(b"")  # never read: the model is refused first
    out = _cli_one_line(["dehaze", str(photo), "--model", "joint", "--weights", str(path),
                         "--out", str(tmp_path / "out")], path)
    assert out.startswith(f"hazebench: error: model 'joint' could not be built: {path} is not a readable checkpoint")
    _cli_one_line(["train", "joint", "--variant", "small", "--encoder-weights", str(path),
                   "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run")], path)
    _cli_one_line(["train", "rgbdepth", "--encoder", "resnet18", "--decoder", "deconv3", "--encoder-weights",
                   str(path), "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run")], path)
    assert not path.with_suffix(".ran").exists()


def test_the_cli_says_a_checkpoint_does_not_fit_in_one_line(tmp_path):
    path = _checkpoint(tmp_path / "best.pt", JointTask("small").describe(), JointNet(SMALL))
    photo = tmp_path / "photo.png"
    photo.write_bytes(b"")
    out = _cli_one_line(["dehaze", str(photo), "--model", "joint", "--weights", str(path),
                         "--out", str(tmp_path / "out")], path)
    assert "does not fit model 'joint'" in out


# -- a model whose constructor fails -------------------------------------------------------------


@pytest.fixture
def failing_plugins(tmp_path, monkeypatch):
    """Registered models (the entry-point group, as a third-party package declares them) whose
    constructors fail: with our error type, with another, or by quitting."""
    site = tmp_path / "site"
    dist = site / "failing_models-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: failing-models\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[hazebench.models]\nrefuses = failing_models:Refuses\ncrashes = failing_models:make_crash\n"
        "quits = failing_models:Quits\n")
    (site / "failing_models.py").write_text(
        "import sys\n"
        "class Refuses:\n    name = 'refuses'\n"
        "    def __init__(self, weights=None):\n        raise ValueError('cannot build')\n"
        "    def predict(self, hazy):\n        return None\n"
        "def make_crash():\n    raise RuntimeError('the GPU\\nis on fire')\n"
        "class Quits:\n    name = 'quits'\n"
        "    def __init__(self):\n        sys.exit(3)\n"
        "    def predict(self, hazy):\n        return None\n"
    )
    monkeypatch.syspath_prepend(str(site))
    return tmp_path


def test_a_factory_that_raises_names_the_model(failing_plugins, monkeypatch):
    with pytest.raises(ModelError, match=r"^model 'refuses' could not be built: cannot build$"):
        load_model("refuses")
    with pytest.raises(ModelError, match=r"^model 'refuses' could not be built: cannot build$"):
        load_model("refuses", weights="w.pt")
    with pytest.raises(ModelError, match=r"^model 'crashes' could not be built: RuntimeError: the GPU is on fire$"):
        load_model("crashes")
    with pytest.raises(ModelError, match=r"^model 'quits' could not be built: SystemExit: 3$"):
        load_model("quits")
    photo = failing_plugins / "photo.png"
    photo.write_bytes(b"")
    for name, cause in (("refuses", "cannot build"), ("crashes", "RuntimeError: the GPU is on fire")):
        result = CliRunner().invoke(main, ["dehaze", str(photo), "--model", name, "--out", str(failing_plugins / "o")])
        assert result.exit_code == 2
        assert result.output == f"hazebench: error: model {name!r} could not be built: {cause}\n"
    # hazebench's own error that names the model already is not prefixed a second time
    from hazebench.baselines.joint.model import JointModel

    monkeypatch.setattr(JointModel, "shipped_weights", None)
    with pytest.raises(ModelError, match=r"^model 'joint' needs --weights"):
        load_model("joint")



def test_exporting_a_checkpoint_that_is_no_training_run_is_one_line(tmp_path):
    from hazebench.train import export_weights

    path = _checkpoint(tmp_path / "bare.pt", JointTask("small").describe(), JointNet(SMALL))
    with pytest.raises(ValueError, match=r"bare\.pt is not a training checkpoint of `hazebench train` \(no "
                                         r"train_config, epoch, best, dataset_fingerprint, protocol\)"):
        export_weights(path, tmp_path / "slim.pt")
    assert not (tmp_path / "slim.pt").exists()


def test_training_on_a_folder_that_is_no_dataset_makes_no_run_folder(tmp_path):
    from hazebench.dataset import DatasetError
    from hazebench.train import train

    (tmp_path / "data").mkdir()
    with pytest.raises(DatasetError, match=r"is not a complete hazebench dataset"):
        train(JointTask("small"), tmp_path / "data", tmp_path / "run")
    assert not (tmp_path / "run").exists()
