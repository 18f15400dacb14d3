"""The one bridge between disk and models: ``config.json`` + ``model.safetensors`` + a ``README.md`` card.

Any `nn.Module` whose constructor takes a single dataclass config and that names it as
``config_class`` (with a ``kind`` string) can be saved and loaded::

    save_pretrained(model, model.config, "assets/checkpoints/skeleton-backbone", card={"steps": 2000})
    model = load_pretrained(SkeletonBackbone, "assets/checkpoints/skeleton-backbone")

``config.json`` holds ``{"kind", "format_version", "config": {...}}``; nested dataclasses become
nested objects and come back as dataclasses (tuples as tuples). Weights load with ``strict=True``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from safetensors.torch import load_file, save_file
from torch import nn

from .errors import RigError

FORMAT_VERSION = 1
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CARD_NAME = "README.md"

M = TypeVar("M", bound=nn.Module)
C = TypeVar("C")


def config_to_dict(config: Any) -> dict:
    """A dataclass config as plain JSON-able data (nested dataclasses become dicts, tuples lists)."""
    if not dataclasses.is_dataclass(config):
        raise TypeError(f"expected a dataclass config, got {type(config).__name__}")
    return json.loads(json.dumps(dataclasses.asdict(config)))


def config_from_dict(cls: type[C], data: dict) -> C:
    """Rebuild a dataclass config from `config_to_dict` output.

    Args:
        cls: the dataclass type.
        data: its fields; missing fields take their defaults.

    Returns:
        An instance of ``cls``.

    Raises:
        RigError: for a field the dataclass does not have.
    """
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    data = _drop_retired(cls, data)
    unknown = sorted(set(data) - names)
    if unknown:
        raise RigError(f"{cls.__name__} has no field(s) {unknown}; the config was written by another version.")
    return cls(**{k: _coerce(hints[k], v) for k, v in data.items()})


def _drop_retired(cls: type, data: dict) -> dict:
    """``data`` without the fields ``cls.RETIRED`` names (moved elsewhere, or variants no longer built).

    A retired field maps to None (dropped whatever its value: an inference option, now in the pipeline
    config) or to the value that meant "off"; a config that had such a variant on cannot be rebuilt.
    """
    retired = getattr(cls, "RETIRED", {})
    for name in sorted(set(data) & set(retired)):
        off = retired[name]
        if off is not None and data[name] != off:
            raise RigError(
                f"This {cls.__name__} was trained with {name}={data[name]!r}, a variant this version no longer "
                "builds (docs/DEVIATIONS.md names the commit that had it)."
            )
    return {k: v for k, v in data.items() if k not in retired}


def _coerce(tp: Any, value: Any) -> Any:
    if value is None:
        return None
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return config_from_dict(tp, value)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if arg is not type(None):
                return _coerce(arg, value)
    if origin is tuple and isinstance(value, list):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        return tuple(_coerce(a, v) for a, v in zip(args, value)) if args else tuple(value)
    if origin is list and isinstance(value, list):
        (arg,) = typing.get_args(tp) or (Any,)
        return [_coerce(arg, v) for v in value]
    if tp is float and isinstance(value, int):
        return float(value)
    return value


def render_card(title: str, card: dict) -> str:
    """Markdown model card: a title, then one table per section (nested dicts become sections)."""
    lines = [f"# {title}", ""]
    flat = {k: v for k, v in card.items() if not isinstance(v, dict)}
    if flat:
        lines += ["| field | value |", "|---|---|"] + [f"| {k} | {_cell(v)} |" for k, v in flat.items()] + [""]
    for key, sub in card.items():
        if isinstance(sub, dict):
            lines += [f"## {key}", "", "| field | value |", "|---|---|"]
            lines += [f"| {k} | {_cell(v)} |" for k, v in sub.items()] + [""]
    return "\n".join(lines)


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def save_pretrained(model: nn.Module, config: Any, directory: str | os.PathLike, card: dict | None = None) -> Path:
    """Write ``config.json``, ``model.safetensors`` and a ``README.md`` model card.

    Args:
        model: the module; its ``kind`` attribute (or class name) is recorded.
        config: the dataclass the model was built from.
        directory: created if missing; existing files are overwritten.
        card: what the card should say (data, steps, wall time, hardware, metrics…); nested dicts
            become sections. Also kept under ``"card"`` in ``config.json`` for programs.

    Returns:
        The directory.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    kind = getattr(model, "kind", type(model).__name__)
    meta = {"kind": kind, "format_version": FORMAT_VERSION, "config": config_to_dict(config), "card": card or {}}
    # safetensors refuses shared or strided storage: store contiguous copies
    state = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    tmp = directory / (WEIGHTS_NAME + ".tmp")
    save_file(state, str(tmp), metadata={"kind": kind, "format_version": str(FORMAT_VERSION)})
    os.chmod(tmp, 0o644)  # safetensors writes 0600; weights are meant to be shared
    os.replace(tmp, directory / WEIGHTS_NAME)  # never leave a half-written weights file behind
    (directory / CONFIG_NAME).write_text(json.dumps(meta, indent=2) + "\n")
    (directory / CARD_NAME).write_text(render_card(f"ViP-Rig {kind}", card or {}))
    return directory


def read_config(directory: str | os.PathLike) -> dict:
    """The raw ``config.json`` of a saved model (``kind``, ``format_version``, ``config``, ``card``).

    Raises:
        RigError: when the folder has no readable config.
    """
    path = Path(directory) / CONFIG_NAME
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise RigError(f"Cannot read model config {path}: {err}. Is this a saved ViP-Rig model folder?") from err
    if not isinstance(meta, dict) or "config" not in meta or "kind" not in meta:
        raise RigError(f"{path} is not a ViP-Rig model config (needs 'kind' and 'config').")
    if int(meta.get("format_version", 0)) > FORMAT_VERSION:
        raise RigError(f"{path} has format_version {meta['format_version']}; this ViP-Rig reads ≤ {FORMAT_VERSION}.")
    return meta


def save_config_file(config: Any, path: str | os.PathLike) -> Path:
    """Write a dataclass config alone as JSON (a pipeline config beside the model folders, a recipe)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(config_to_dict(config), indent=2) + "\n")
    return path


def read_json_object(path: str | os.PathLike, what: str) -> dict:
    """A JSON file that must hold one object (a config file, a recipe).

    Args:
        path: the file; what: what it should hold, for the messages ("a recipe", "a PipelineConfig").

    Raises:
        RigError: when the file cannot be read or parsed, or holds something other than an object.
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise RigError(f"Cannot read {what} from {path}: {err}.") from err
    if not isinstance(data, dict):
        raise RigError(f"{path} does not hold {what} (expected a JSON object).")
    return data


def load_config_file(config_class: type[C], path: str | os.PathLike) -> C:
    """The dataclass config `save_config_file` wrote.

    Raises:
        RigError: when the file cannot be read or has fields the dataclass does not.
    """
    return config_from_dict(config_class, read_json_object(path, f"a {config_class.__name__}"))


def load_config(config_class: type[C], directory: str | os.PathLike) -> C:
    """The dataclass config saved in ``directory``."""
    return config_from_dict(config_class, read_config(directory)["config"])


def load_pretrained(cls: type[M], directory: str | os.PathLike, *, map_location: str = "cpu") -> M:
    """Build ``cls(config)`` from ``config.json`` and load ``model.safetensors`` strictly.

    Args:
        cls: a module class with ``config_class`` (and ``kind``).
        directory: a folder written by `save_pretrained`.
        map_location: device for the weights.

    Returns:
        The model in eval mode.

    Raises:
        RigError: when the folder is missing files, holds another kind of model, or the weights do not
            match the config.
    """
    meta = read_config(directory)
    kind = getattr(cls, "kind", cls.__name__)
    if meta["kind"] != kind:
        raise RigError(f"{directory} holds a {meta['kind']!r} model, not {kind!r}.")
    config = config_from_dict(cls.config_class, meta["config"])
    model = cls(config)
    path = Path(directory) / WEIGHTS_NAME
    if not path.is_file():
        raise RigError(f"Model weights {path} are missing; re-run training or re-download the checkpoint.")
    state = load_file(str(path), device=map_location)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise RigError(f"Weights in {path} do not match the saved config: {err}") from err
    return model.to(map_location).eval()
