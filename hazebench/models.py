"""The model interface and the registry every model, ours or a stranger's, goes through.

A model is any object with a ``name`` and a ``predict(hazy) -> Prediction`` method (subclass
:class:`Model` for the defaults, or don't). It receives an H x W x 3 float32 RGB image in
[0, 1] at the protocol's input size and returns a :class:`Prediction` whose fields are all
optional. ``predict_batch`` may be defined for models that batch.

Models are found through the entry-point group ``hazebench.models`` (hazebench's own
baselines are registered the same way), or named directly as ``package.module:attr`` or
``path/to/file.py:attr``, where ``attr`` is a class, a factory function or an instance.
``DEHAZER+DEPTH`` names a pipeline of two (:mod:`hazebench.pipelines`). The contract itself,
and the check of every prediction, is :mod:`hazebench.contract`.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata
import importlib.util
import inspect
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hazebench import pipelines
from hazebench.contract import OUTPUTS, Model, ModelError, Prediction, model_outputs
from hazebench.pipelines import PipelineModel

# the contract (hazebench.contract) is re-exported here, where a third party has always found it
__all__ = [
    "OUTPUTS",
    "Prediction",
    "Model",
    "model_parameters",
    "parse_model_params",
    "params_text",
    "ModelError",
    "ENTRY_POINT_GROUP",
    "registered_models",
    "load_model",
    "model_outputs",
    "describe_registered",
    "registered_task",
    "trainable_models",
    "PipelineModel",
    "pipeline_parameters",
]

ENTRY_POINT_GROUP = "hazebench.models"


def registered_models() -> dict[str, importlib.metadata.EntryPoint]:
    """Name -> entry point of every model in the ``hazebench.models`` group."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _is_file_spec(module_part: str) -> bool:
    return module_part.endswith(".py") or "/" in module_part or "\\" in module_part


def canonical_spec(spec: str) -> str:
    """``spec`` as recorded with results: a ``file.py:attr`` spec with the file's absolute
    path, so that one model named from two folders (or as a relative and an absolute path) is
    one model; other specs as they are."""
    module_part, _, attr = spec.rpartition(":")
    if module_part and attr and _is_file_spec(module_part) and Path(module_part).is_file():
        return f"{Path(module_part).resolve()}:{attr}"
    return spec


def _import_target(spec: str):
    module_part, _, attr = spec.rpartition(":")
    if not module_part or not attr:
        raise ModelError(f"model target {spec!r} must be NAME, package.module:attr or path/to/file.py:attr")
    if _is_file_spec(module_part):
        path = Path(module_part)
        if not path.is_file():
            raise ModelError(f"model file not found: {path}")
        mod_name = f"hazebench_user_model_{abs(hash(str(path.resolve())))}"
        loader_spec = importlib.util.spec_from_file_location(mod_name, path)
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[mod_name] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as exc:
            del sys.modules[mod_name]
            raise ModelError(f"{path} failed to import: {type(exc).__name__}: {exc}") from exc
    else:
        try:
            module = importlib.import_module(module_part)
        except ImportError as exc:
            raise ModelError(f"cannot import module {module_part!r} for model {spec!r}: {exc}") from exc
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ModelError(f"{module_part} has no attribute {attr!r}") from None


def _instantiate(target, spec: str, weights: str | None, kwargs: dict[str, Any]):
    if inspect.isclass(target) or (callable(target) and not hasattr(target, "predict")):
        try:
            params = inspect.signature(target).parameters
        except (TypeError, ValueError):
            params = {}
        if weights is not None:
            if "weights" not in params:
                raise ModelError(f"model {spec!r} takes no weights (its constructor has no 'weights' argument)")
            model = _built(spec, target, weights=weights, **kwargs)
        else:
            model = _built(spec, target, **kwargs)
    else:
        model = target
        if kwargs:
            raise ModelError(f"model {spec!r} is an instance: it takes no --set parameters")
        if weights is not None:
            if not hasattr(model, "load_weights"):
                raise ModelError(f"model {spec!r} is an instance without load_weights(): cannot use --weights")
            _built(spec, model.load_weights, weights)
    if not callable(getattr(model, "predict", None)):
        raise ModelError(f"{spec!r} gave {type(model).__name__}, which has no predict(hazy) method")
    if not getattr(model, "name", None):
        raise ModelError(f"model {spec!r} has no name")
    return model


def _built(spec: str, make, *args, **kwargs):
    """``make(*args, **kwargs)``: a model's constructor, factory or ``load_weights``, whose
    failure (SystemExit included) becomes a :class:`ModelError` of one line that names the model
    spec and the cause."""
    try:
        return make(*args, **kwargs)
    except (Exception, SystemExit) as exc:
        why = " ".join((str(exc) if isinstance(exc, ValueError | OSError) else _why(exc)).split())
        why = why or type(exc).__name__
        if len(why) > 400:  # torch's load_state_dict lists every key: the start says what is wrong
            why = why[:400] + " ..."
        if isinstance(exc, ModelError) and why.startswith(f"model {spec!r}"):
            raise  # hazebench's own error for this model says so already
        raise ModelError(f"model {spec!r} could not be built: {why}") from exc


def _target(spec: str):
    """The class, factory or instance that ``spec`` names (see :func:`load_model`)."""
    if ":" not in spec:
        registry = registered_models()
        if spec not in registry:
            close = difflib.get_close_matches(spec, list(registry), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ModelError(
                f"unknown model {spec!r}{hint} Registered models: {', '.join(sorted(registry)) or 'none'} "
                "(or name one as package.module:attr or path/to/file.py:attr)"
            )
        try:
            return registry[spec].load()
        except Exception as exc:
            raise ModelError(f"registered model {spec!r} ({registry[spec].value}) failed to load: {_why(exc)}") from exc
    return _import_target(spec)


_NOT_PARAMETERS = {"self", "weights"}  # --weights has its own option


def model_parameters(target) -> dict[str, Any]:
    """The keyword arguments a model (class or factory) takes, name -> default: a classical
    prior's (:class:`PriorModel`-like, a ``method``) those of its method after the image, any
    other's those of its constructor, but ``weights``. Arguments without a default are left out."""
    fn = getattr(target, "method", None) if inspect.isclass(target) else None
    if fn is not None:
        params = list(inspect.signature(fn).parameters.values())[1:]  # after the image
    else:
        try:
            params = list(inspect.signature(target).parameters.values())
        except (TypeError, ValueError):
            return {}
    return {p.name: p.default for p in params if p.name not in _NOT_PARAMETERS
            and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.default is not inspect.Parameter.empty}


def parse_model_params(spec: str, pairs: Sequence[str]) -> dict[str, Any]:
    """``["omega=0.8", "patch=7"]`` -> ``{"omega": 0.8, "patch": 7}``, typed as the model's
    defaults are (bool, int, float, str; a default of None takes the text as written).

    Raises
    ------
    ModelError
        A pair without ``=``, a name the model does not take (the ones it does listed), a name
        given twice, or a value that is not of the default's type.
    """
    if not pairs:
        return {}
    known = pipeline_parameters(spec) if pipelines.is_pipeline(spec) else model_parameters(_target(spec))
    out: dict[str, Any] = {}
    for pair in pairs:
        name, eq, text = pair.partition("=")
        name = name.strip()
        if not eq or not name:
            raise ModelError(f"--set {pair!r}: write NAME=VALUE")
        if name not in known:
            choices = ", ".join(f"{k}={v!r}" for k, v in known.items()) or "none"
            raise ModelError(f"model {spec!r} has no parameter {name!r}; its parameters (with defaults): {choices}")
        if name in out:
            raise ModelError(f"--set {name} given twice")
        out[name] = _typed(spec, name, text.strip(), known[name])
    return out


def _typed(spec: str, name: str, text: str, default: Any) -> Any:
    kind = type(default)
    try:
        if isinstance(default, bool):
            if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return text.lower() in ("true", "1", "yes")
        if isinstance(default, int | float):
            return kind(text)
        return text  # a str, or None: the text as written
    except ValueError:
        raise ModelError(f"model {spec!r}: {name}={text!r} is not a {kind.__name__} (the default is "
                         f"{default!r})") from None


def params_text(params: dict[str, Any] | None) -> str:
    """The canonical text of a model's parameters, ``"omega=0.8,patch=7"`` (sorted; "" for none):
    what leaderboards key rows by and results folders are named with."""
    return ",".join(f"{k}={params[k]!r}" if isinstance(params[k], str) else f"{k}={params[k]}"
                    for k in sorted(params or {}))


def load_model(spec: str, *, weights: str | None = None, params: dict[str, Any] | None = None):
    """Build the model named by ``spec``.

    Parameters
    ----------
    spec : str
        A registered name (``hazebench models list``), ``package.module:attr`` or
        ``path/to/file.py:attr``; ``attr`` a class, a factory or an instance.
    weights : str, optional
        Passed to the class or factory as ``weights=``, or to an instance's ``load_weights``.
    params : dict, optional
        The model's own keyword arguments (:func:`parse_model_params` makes them from
        ``--set`` text), passed to the class or factory; the model validates their values.

    Raises
    ------
    ModelError
        Unknown names (listing the registered ones and suggesting the closest), targets that
        do not import, objects that are not models, or a constructor, factory or
        ``load_weights`` that fails (naming ``spec`` and the cause: an unreadable weights file,
        for one).
    """
    if pipelines.is_pipeline(spec):
        return pipelines.build_pipeline(spec, weights, params or {}, _build_stage)
    return _build_stage(spec, weights, params or {})


def _build_stage(spec: str, weights: str | None, params: dict[str, Any]):
    return _instantiate(_target(spec), spec, weights, params)


def pipeline_parameters(spec: str) -> dict[str, Any]:
    """A pipeline's parameters: each stage's, named ``STAGE.NAME`` (``dcp.omega``)."""
    return pipelines.stage_parameters(spec, lambda stage: model_parameters(_target(stage)))


def _why(exc: Exception) -> str:
    if isinstance(exc, ModuleNotFoundError) and exc.name == "torch":
        return "needs torch: pip install 'hazebench[nets]' (or torch==2.13.0 first where a CPU build lies on disk)"
    return f"{type(exc).__name__}: {exc}"


def describe_registered() -> list[dict[str, Any]]:
    """Name, target, declared outputs, ``depth_scale_free``, ``needs_weights`` and
    ``demo_tuples`` of every registered model, and ``error``: why it failed to load, or None (loads their classes)."""
    rows = []
    for name, ep in sorted(registered_models().items()):
        try:
            target = ep.load()
            outputs = model_outputs(target)
            scale_free = bool(getattr(target, "depth_scale_free", False))
            needs_weights = bool(getattr(target, "needs_weights", False))
            demo_tuples = getattr(target, "demo_tuples", None)
            error = None
        except Exception as exc:  # a broken plug-in must not hide the others
            outputs, scale_free, needs_weights, demo_tuples, error = None, False, False, None, _why(exc)
        rows.append({"name": name, "target": ep.value, "outputs": outputs, "depth_scale_free": scale_free,
                     "needs_weights": needs_weights, "demo_tuples": demo_tuples, "error": error})
    return rows


def trainable_models() -> dict[str, str | None]:
    """The registered models that may be trained (``hazebench train NAME``): those that load
    and declare a training task (None), and those that do not load here, with why (without
    torch, say: whether they declare a task cannot be known until they load)."""
    names: dict[str, str | None] = {}
    for name in sorted(registered_models()):
        try:
            if getattr(_target(name), "task", None) is not None:
                names[name] = None
        except ModelError as exc:
            names[name] = str(exc)
    return names


def registered_task(name: str):
    """The training task class that registered model ``name`` declares as ``task``.

    Raises
    ------
    ModelError
        An unknown name, a model that does not load, or one that declares no task.
    """
    task = getattr(_target(name), "task", None)
    if task is None:
        raise ModelError(f"model {name!r} declares no training task (a 'task' attribute)")
    return task
