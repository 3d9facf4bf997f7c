"""``hf-depth``: Hugging Face ``transformers`` depth models (Depth Anything, DPT, ZoeDepth) from a
saved folder, run end to end through ``evaluate`` on tiny randomly initialised models built
here from their configs (nothing is downloaded: the machines have no network but PyPI).

The tests that build a model skip, saying why, where transformers is not installed (the ``hf``
extra); the refusals of folders that are not saved models need no transformers."""

from __future__ import annotations

import json
import socket
import types

import numpy as np
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.harness import evaluate
from hazebench.leaderboard import read_leaderboard
from hazebench.models import ModelError, load_model
from tests.support import small_rooms_dataset

NO_HF = "transformers is not installed (pip install 'hazebench[hf]'): the hf-depth tests need it"
# our resize of predicted_depth against transformers' own post-processing: the same float32
# interpolation, so rounding only
TOL_POST = 1e-5


def _hf():
    return pytest.importorskip("transformers", reason=NO_HF)


def _jitter(net, seed: int):
    """Random weights of a usable spread: a fresh init leaves some heads constant (zero biases
    through ReLU or softplus), and a constant map tests nothing."""
    import torch

    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.2 * torch.randn(p.shape, generator=g))
    return net


def _save(net, processor, folder):
    net.save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder


def _dpt_processor(hf, **kw):
    cls = getattr(hf, "DPTImageProcessorPil", None) or hf.DPTImageProcessor
    return cls(**kw)


def build_depth_anything(hf, folder, *, metric: bool = False):
    """Depth Anything (V2 layout: DINOv2 backbone, DPT-style neck, relative ReLU head or metric
    sigmoid head), 2 layers of width 16, 14-pixel patches; its processor as Depth Anything's (keep
    the aspect ratio, multiples of 14, bicubic, ImageNet mean and std) at 56 x 56."""
    backbone = hf.Dinov2Config(hidden_size=16, num_hidden_layers=2, num_attention_heads=2, intermediate_size=32,
                               patch_size=14, image_size=56, out_features=["stage1", "stage2"],
                               reshape_hidden_states=False)
    config = hf.DepthAnythingConfig(backbone_config=backbone, neck_hidden_sizes=[8, 16], reassemble_factors=[2, 1],
                                    reassemble_hidden_size=16, fusion_hidden_size=8, head_hidden_size=4,
                                    depth_estimation_type="metric" if metric else "relative",
                                    max_depth=20 if metric else 1)
    net = _jitter(hf.DepthAnythingForDepthEstimation(config), 1).eval()
    proc = _dpt_processor(hf, size={"height": 56, "width": 56}, keep_aspect_ratio=True, ensure_multiple_of=14,
                          resample=3, image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225])
    return _save(net, proc, folder)


def build_dpt(hf, folder):
    """DPT (ViT backbone, the MiDaS v3 layout), 2 layers of width 16, 8-pixel patches, 32 x 32
    square input as dpt-large's processor (no aspect ratio kept)."""
    config = hf.DPTConfig(hidden_size=16, num_hidden_layers=2, num_attention_heads=2, intermediate_size=32,
                          image_size=32, patch_size=8, backbone_out_indices=[0, 1], neck_hidden_sizes=[8, 16],
                          reassemble_factors=[2, 1], fusion_hidden_size=8, head_in_index=-1)
    net = _jitter(hf.DPTForDepthEstimation(config), 2).eval()
    return _save(net, _dpt_processor(hf, size={"height": 32, "width": 32}, keep_aspect_ratio=False), folder)


def build_zoedepth(hf, folder):
    """ZoeDepth (BEiT backbone, one metric bin head of 4 bins over 0.001-10 m), 4 layers of width
    16; its processor pads by reflection, keeps the aspect ratio, multiples of 8, about 32 x 32."""
    backbone = hf.BeitConfig(image_size=32, patch_size=8, hidden_size=16, num_hidden_layers=4, num_attention_heads=2,
                             intermediate_size=32, use_relative_position_bias=True, reshape_hidden_states=False,
                             out_features=["stage1", "stage2", "stage3", "stage4"])
    config = hf.ZoeDepthConfig(backbone_config=backbone, neck_hidden_sizes=[8, 8, 8, 8], fusion_hidden_size=8,
                               num_relative_features=4, bottleneck_features=8, bin_embedding_dim=8,
                               num_attractors=[2, 2, 2, 2],
                               bin_configurations=[{"n_bins": 4, "min_depth": 0.001, "max_depth": 10.0}])
    net = _jitter(hf.ZoeDepthForDepthEstimation(config), 3).eval()
    cls = getattr(hf, "ZoeDepthImageProcessorPil", None) or hf.ZoeDepthImageProcessor
    return _save(net, cls(size={"height": 32, "width": 32}, ensure_multiple_of=8), folder)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """Family -> folder of a tiny saved model (built once for the module)."""
    hf = _hf()
    hf.utils.logging.disable_progress_bar()
    root = tmp_path_factory.mktemp("hf")
    return {"depth_anything": build_depth_anything(hf, root / "da"),
            "depth_anything_metric": build_depth_anything(hf, root / "da-metric", metric=True),
            "dpt": build_dpt(hf, root / "dpt"), "zoedepth": build_zoedepth(hf, root / "zoe")}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return small_rooms_dataset(tmp_path_factory.mktemp("hfdata"), train=1, test=2, size=(48, 64))


def _image(shape=(72, 100), seed=0):
    return np.random.default_rng(seed).random((*shape, 3), dtype=np.float32)


# -- the done-when: a Depth Anything-style model through evaluate, scale-and-shift aligned --------


def test_depth_anything_runs_through_evaluate_with_scale_and_shift(saved, data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    board = tmp_path / "board.csv"
    runner = CliRunner()
    base = ["evaluate", "--model", "hf-depth", "--weights", str(saved["depth_anything"]), "--data", str(data),
            "--leaderboard", str(board)]
    r = runner.invoke(main, base)
    assert r.exit_code == 0, r.output
    assert "hf-depth on small v3 / test: 4 tuples" in r.output and "depth scaling: scale-shift" in r.output
    r = runner.invoke(main, [*base, "--depth-align", "scale-shift", "--depth-crop", "eigen", "--depth-cap", "10"])
    assert r.exit_code == 0, r.output
    assert "depth scaling: scale-shift (crop eigen, cap 10 m)" in r.output
    df = read_leaderboard(board)
    assert len(df) == 2 and set(df.model) == {"hf-depth"} and set(df.depth_scaling) == {"scale-shift"}
    row = df[df.depth_crop == "eigen"].iloc[0]
    assert (row.depth_align, row.depth_cap, row.n_tuples) == ("scale-shift", 10.0, 4)
    assert np.isfinite(row.depth_rmse) and 0 <= row.depth_delta1 <= 1
    out = next((tmp_path / "results").glob("hf-depth_small_test_w*_align-scale-shift_crop-eigen_cap10"))
    rec = json.loads((out / "run.json").read_text())
    assert rec["depth_scoring"] == {"align": "scale-shift", "crop": "eigen", "cap": 10.0}
    assert rec["model"]["weights"]["path"] == str(saved["depth_anything"].resolve())
    assert len(rec["model"]["weights"]["sha256"]) == 64  # the folder's checksum keys the row
    assert row.weights_sha256 == rec["model"]["weights"]["sha256"]


@pytest.mark.parametrize("family, scaling", [("dpt", "scale-shift"), ("zoedepth", "none"),
                                             ("depth_anything_metric", "none")])
def test_each_family_runs_end_to_end(saved, data, tmp_path, family, scaling):
    """Relative models (DPT) are aligned by scale and shift, metric ones (ZoeDepth, Depth
    Anything metric) scored as they are."""
    res = evaluate("hf-depth", data, weights=str(saved[family]), out=tmp_path / "r")
    assert (res.tuples.depth_scaling == scaling).all() and res.tuples.depth_rmse.notna().all()
    assert res.record["model"]["outputs"] == ["depth"]


def test_dehaze_then_depth_beside_it_on_the_same_tuples(saved, data, tmp_path):
    """``dcp+hf-depth``: the relative model's disparity on DCP's dehazed image, aligned as the
    model's own row is, on the same tuples."""
    weights = str(saved["depth_anything"])
    alone = evaluate("hf-depth", data, weights=weights, out=tmp_path / "alone")
    piped = evaluate("dcp+hf-depth", data, weights=weights, out=tmp_path / "piped")
    assert piped.record["model"]["name"] == "dcp+hf-depth"
    assert (piped.tuples.depth_scaling == "scale-shift").all() and piped.tuples.ssim_dehazed.notna().all()
    assert list(piped.tuples.tuple_id) == list(alone.tuples.tuple_id)
    assert not np.allclose(piped.tuples.depth_rmse, alone.tuples.depth_rmse)  # the dehazing changed the input


def test_output_meaning_from_the_config_and_its_override(saved):
    from hazebench.baselines.hf_depth import output_kind

    kinds = {f: load_model("hf-depth", weights=str(p)).output for f, p in saved.items()}
    assert kinds == {"depth_anything": "relative", "depth_anything_metric": "metric", "dpt": "relative",
                     "zoedepth": "metric"}
    img = _image()
    p = load_model("hf-depth", weights=str(saved["depth_anything"])).predict(img)
    assert p.depth is None and p.disparity.shape == img.shape[:2] and p.disparity.dtype == np.float32
    p = load_model("hf-depth", weights=str(saved["zoedepth"])).predict(img)
    assert p.disparity is None and p.depth.shape == img.shape[:2] and p.depth.min() >= 0
    forced = load_model("hf-depth", weights=str(saved["depth_anything"]), params={"output": "metric"})
    assert forced.output == "metric" and forced.predict(img).depth is not None
    assert output_kind({"model_type": "glpn"}) == "metric"
    with pytest.raises(ModelError, match="DINOv2 backbone.*--set output=relative"):
        output_kind({"model_type": "dpt", "backbone_config": {"model_type": "dinov2"}})
    with pytest.raises(ModelError, match="cannot tell.*'depth_pro'"):
        output_kind({"model_type": "depth_pro"})
    assert output_kind({"model_type": "depth_pro"}, "metric") == "metric"
    with pytest.raises(ModelError, match="output must be one of auto, relative, metric"):
        output_kind({"model_type": "dpt"}, "disparity")


def _transformers_depth(folder: str, img: np.ndarray, **post) -> np.ndarray:
    """The reference: the folder's processor on the 8-bit image, the model, and transformers' own
    post_process_depth_estimation(**post)."""
    import torch
    from transformers import AutoImageProcessor, AutoModelForDepthEstimation

    proc = AutoImageProcessor.from_pretrained(folder, local_files_only=True)
    net = AutoModelForDepthEstimation.from_pretrained(folder, local_files_only=True).eval()
    u8 = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
    with torch.no_grad():
        out = net(**proc(images=u8, return_tensors="pt"))
    want = proc.post_process_depth_estimation(out, **post)[0]["predicted_depth"].numpy()
    assert np.ptp(want) > 0  # not a constant map
    return want


def _assert_post_close(got: np.ndarray, want: np.ndarray) -> None:
    np.testing.assert_allclose(got, want, atol=TOL_POST * float(np.abs(want).max()))


@pytest.mark.parametrize("family", ["depth_anything", "dpt"])
def test_prediction_is_transformers_own_pipeline(saved, family):
    """Differential: our prediction equals the folder's processor on the 8-bit image, the model,
    and transformers' post_process_depth_estimation to the input size."""
    img = _image()
    folder = str(saved[family])
    want = _transformers_depth(folder, img, target_sizes=[img.shape[:2]])
    _assert_post_close(load_model("hf-depth", weights=folder).predict(img).disparity, want)


def test_zoedepth_padding_is_removed_as_transformers_does(saved, monkeypatch):
    """ZoeDepth's post-processing (resize to the padded size, cut int(sqrt(h/2) * 3) rows and
    int(sqrt(w/2) * 3) columns off each side) through transformers' own code, with its
    torchvision resize stood in for by torch's bicubic interpolation (what torchvision's resize of
    a tensor with antialias=False is), torchvision being unavailable here."""
    import torch.nn.functional as F
    import transformers.models.zoedepth.image_processing_pil_zoedepth as zoe_pil

    def resize(t, size, interpolation, antialias):
        assert interpolation == "bicubic" and antialias is False
        return F.interpolate(t[None], size=list(size), mode="bicubic", align_corners=False)[0]

    monkeypatch.setattr(zoe_pil, "tvF", types.SimpleNamespace(
        resize=resize, InterpolationMode=types.SimpleNamespace(BICUBIC="bicubic")), raising=False)
    img = _image((60, 90), seed=1)
    folder = str(saved["zoedepth"])
    want = _transformers_depth(folder, img, source_sizes=[img.shape[:2]])
    _assert_post_close(load_model("hf-depth", weights=folder).predict(img).depth, np.maximum(want, 0))


def test_batches_predict_what_single_images_do(saved):
    model = load_model("hf-depth", weights=str(saved["depth_anything"]))
    imgs = [_image(seed=s) for s in range(3)]
    batch = model.predict_batch(imgs)
    for img, p in zip(imgs, batch):
        np.testing.assert_allclose(p.disparity, model.predict(img).disparity, rtol=1e-5, atol=1e-6)


def test_loading_touches_no_network(saved, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("hf-depth tried to open a network connection")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    model = load_model("hf-depth", weights=str(saved["dpt"]))
    assert model.predict(_image()).disparity is not None


# -- folders that are not saved models: one line, no traceback ---------------------------------------


def _refused(args, match):
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, r.output
    lines = [line for line in r.output.splitlines() if line.strip() and not line.startswith("evaluate ")]
    assert len(lines) == 1 and lines[0].startswith("hazebench: error:"), r.output
    assert "Traceback" not in r.output
    assert match in lines[0], lines[0]


def test_a_folder_that_is_not_a_saved_model_is_refused_in_one_line(data, tmp_path):
    base = ["evaluate", "--model", "hf-depth", "--data", str(data), "--no-leaderboard", "--out", str(tmp_path / "r")]
    weights_file = tmp_path / "weights.pt"
    weights_file.write_bytes(b"\x80\x02not a folder")
    _refused([*base, "--weights", str(weights_file)], "is a file, not a folder")
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused([*base, "--weights", str(empty)], "it has no config.json")
    (empty / "config.json").write_text("{not json")
    _refused([*base, "--weights", str(empty)], "cannot be read as JSON")
    (empty / "config.json").write_text(json.dumps({"model_type": "depth_anything"}))
    _refused([*base, "--weights", str(empty)], "holds no weights (model.safetensors or pytorch_model.bin)")
    (empty / "model.safetensors").write_bytes(b"")
    _refused([*base, "--weights", str(empty)], "has no preprocessor_config.json")
    _refused(["evaluate", "--model", "hf-depth", "--data", str(data), "--no-leaderboard"], "hf-depth needs --weights")


def test_a_damaged_or_foreign_save_is_refused_in_one_line(saved, data, tmp_path):
    import shutil

    _hf()
    base = ["evaluate", "--model", "hf-depth", "--data", str(data), "--no-leaderboard", "--out", str(tmp_path / "r")]
    cut = shutil.copytree(saved["depth_anything"], tmp_path / "cut")
    blob = (cut / "model.safetensors").read_bytes()
    (cut / "model.safetensors").write_bytes(blob[: len(blob) // 2])
    _refused([*base, "--weights", str(cut)], "transformers cannot load it as a depth-estimation model")
    foreign = shutil.copytree(saved["dpt"], tmp_path / "foreign")
    (foreign / "config.json").write_text(json.dumps({"model_type": "bert"}))
    _refused([*base, "--weights", str(foreign), "--set", "output=metric"], "'bert' model, which is not a depth")
    _refused([*base, "--weights", str(saved["dpt"]), "--set", "output=disparity"], "output must be one of")


def test_a_deeply_nested_config_is_refused_naming_the_file(data, tmp_path):
    """A config.json nested past Python's recursion limit gave a RecursionError naming no file."""
    folder = tmp_path / "deep"
    folder.mkdir()
    (folder / "config.json").write_text("[" * 100_000 + "]" * 100_000)
    base = ["evaluate", "--model", "hf-depth", "--data", str(data), "--no-leaderboard", "--out", str(tmp_path / "r")]
    _refused([*base, "--weights", str(folder)], "config.json cannot be read as JSON (RecursionError)")


def test_a_pickled_weights_file_is_refused_with_a_safe_way_out(saved, data, tmp_path):
    """torch's own text advised weights_only=False, which would run the pickle's code."""
    import fractions
    import pickle
    import shutil

    import torch

    _hf()
    folder = shutil.copytree(saved["depth_anything"], tmp_path / "pickled")
    from safetensors.torch import load_file

    state = load_file(str(folder / "model.safetensors"))
    (folder / "model.safetensors").unlink()

    # an object beyond tensors (a Fraction): torch's weights_only loader refuses it
    torch.save({**state, "extra": fractions.Fraction(1, 3)}, folder / "pytorch_model.bin", pickle_module=pickle)
    base = ["evaluate", "--model", "hf-depth", "--data", str(data), "--no-leaderboard", "--out", str(tmp_path / "r")]
    _refused([*base, "--weights", str(folder)], "holds pickled Python objects beyond tensors")
