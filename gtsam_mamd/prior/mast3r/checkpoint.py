"""Loading MASt3R checkpoints: the official ``.pth`` and the Hugging Face ``config.json`` + safetensors form.

The official file is a ``torch.save`` dict ``{'model': state_dict, 'args': argparse.Namespace}``
whose ``args.model`` is the constructor call, e.g. ``AsymmetricMASt3R(enc_depth=24, ...)``. We parse
that call with ``ast`` (never ``eval``), check that it describes the architecture implemented in
``model.py``, build the network on the meta device and assign the weights strictly.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import pickle
import struct
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from gtsam_mamd.errors import CheckpointError
from gtsam_mamd.prior.mast3r.model import Mast3r, Mast3rConfig

CHECKPOINT_NAME = "MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth"
MODEL_CLASS = "AsymmetricMASt3R"
HF_CONFIG = "config.json"
HF_WEIGHTS = "model.safetensors"

# Constructor defaults of the official classes (CroCoNet, AsymmetricCroCo3DStereo, AsymmetricMASt3R)
# for the arguments that matter here, used when the stored call leaves one out.
_OFFICIAL_DEFAULTS: dict[str, Any] = {
    "img_size": 224, "patch_size": 16, "enc_embed_dim": 768, "enc_depth": 12, "enc_num_heads": 12,
    "dec_embed_dim": 512, "dec_depth": 8, "dec_num_heads": 16, "mlp_ratio": 4, "norm_im2_in_dec": True,
    "pos_embed": "cosine", "output_mode": "pts3d", "head_type": "linear", "depth_mode": ("exp", -math.inf, math.inf),
    "conf_mode": ("exp", 1, math.inf), "desc_mode": "norm", "two_confs": False, "desc_conf_mode": None,
}
# Arguments that only affect training or the portrait trick (forced off, as the official loader does).
_IGNORED = {"mask_ratio", "freeze", "landscape_only"}
_REQUIRED_EXACT = {
    "head_type": "catmlp+dpt",
    "depth_mode": ("exp", -math.inf, math.inf),
    "conf_mode": ("exp", 1, math.inf),
    "desc_mode": "norm",
    "two_confs": True,
    "desc_conf_mode": ("exp", 0, math.inf),
    "norm_im2_in_dec": True,
}
_PATCH_EMBEDS = {"PatchEmbedDust3R", "ManyAR_PatchEmbed"}
_INT_ARGS = ("patch_size", "enc_embed_dim", "enc_depth", "enc_num_heads", "dec_embed_dim", "dec_depth", "dec_num_heads")


def _literal(node: ast.AST) -> Any:
    """A constant, tuple/list of constants, ``inf`` or a signed number; anything else is rejected."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (str, int, float, bool, type(None))):
        return node.value
    if isinstance(node, ast.Name) and node.id == "inf":
        return math.inf
    if isinstance(node, (ast.Tuple, ast.List)):
        return tuple(_literal(e) for e in node.elts)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _literal(node.operand)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"a sign applied to a non-number: {ast.unparse(node)}")
        return -value if isinstance(node.op, ast.USub) else value
    raise ValueError(f"not a literal: {ast.unparse(node)}")


def parse_model_string(text: str) -> dict[str, Any]:
    """The keyword arguments of an ``AsymmetricMASt3R(...)`` call, with tuples for sequences.

    Raises:
        ValueError: not a single call of that class with literal keyword arguments.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"the model string is not a Python expression ({exc.msg})") from None
    call = tree.body
    if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == MODEL_CLASS):
        raise ValueError(f"expected a call {MODEL_CLASS}(...), got {text[:80]!r}")
    if call.args or any(kw.arg is None for kw in call.keywords):
        raise ValueError("the model string may only have keyword arguments")
    return {kw.arg: _literal(kw.value) for kw in call.keywords}


def _as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def config_from_kwargs(kwargs: dict[str, Any]) -> Mast3rConfig:
    """Check constructor arguments against the implemented architecture and return its config.

    Raises:
        ValueError: an unknown argument, or a value this implementation does not reproduce.
    """
    known = set(_OFFICIAL_DEFAULTS) | _IGNORED | {"patch_embed_cls"}
    unknown = sorted(set(kwargs) - known)
    if unknown:
        raise ValueError(f"unknown constructor argument(s) {', '.join(unknown)}")
    args = {**_OFFICIAL_DEFAULTS, **{k: _as_tuple(v) for k, v in kwargs.items()}}
    for key, want in _REQUIRED_EXACT.items():
        if args[key] != want:
            raise ValueError(f"{key}={args[key]!r}, but only {want!r} is implemented")
    if args.get("patch_embed_cls", "PatchEmbedDust3R") not in _PATCH_EMBEDS:
        raise ValueError(f"patch_embed_cls={args['patch_embed_cls']!r}, expected one of {sorted(_PATCH_EMBEDS)}")
    pos = args["pos_embed"]
    try:
        rope_base = float(pos[len("RoPE"):]) if isinstance(pos, str) and pos.startswith("RoPE") else None
    except ValueError:
        rope_base = None
    if rope_base is None:
        raise ValueError(f"pos_embed={pos!r}, but only RoPE<base> (e.g. 'RoPE100') is implemented")
    mode = args["output_mode"]
    prefix = "pts3d+desc"
    if not (isinstance(mode, str) and mode.startswith(prefix) and mode[len(prefix):].isdigit()):
        raise ValueError(f"output_mode={mode!r}, expected 'pts3d+desc<dim>'")
    for key in _INT_ARGS:
        if isinstance(args[key], bool) or not isinstance(args[key], int):
            raise ValueError(f"{key}={args[key]!r}: expected an integer")
    mlp_ratio = args["mlp_ratio"]
    if isinstance(mlp_ratio, bool) or not isinstance(mlp_ratio, (int, float)) or mlp_ratio <= 0:
        raise ValueError(f"mlp_ratio={mlp_ratio!r}: expected a positive number")
    return Mast3rConfig(
        enc_embed_dim=args["enc_embed_dim"], enc_depth=args["enc_depth"], enc_num_heads=args["enc_num_heads"],
        dec_embed_dim=args["dec_embed_dim"], dec_depth=args["dec_depth"], dec_num_heads=args["dec_num_heads"],
        mlp_ratio=float(mlp_ratio), patch_size=args["patch_size"], rope_base=rope_base,
        desc_dim=int(mode[len(prefix):]))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


def read_pth_dict(path: Path, what: str = "MASt3R") -> dict[str, Any]:
    """The ``{'model': state_dict, 'args': ...}`` dict of an official ``.pth``, tensors memory-mapped.

    ``torch.load(weights_only=True)`` admits only tensors, plain containers and ``argparse.Namespace``.

    Raises:
        CheckpointError: not a readable checkpoint, a pickled object outside the allow-list, no
            ``model`` state_dict of tensors or no ``args`` (``what`` names the kind of checkpoint).
    """
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except pickle.UnpicklingError as exc:
        if "Weights only load failed" in str(exc):
            culprit = next((ln.strip() for ln in str(exc).splitlines() if "GLOBAL" in ln), "")
            raise CheckpointError(
                f"{path}: refusing to load a pickled object outside the allow-list (tensors, containers, "
                f"argparse.Namespace){': ' + culprit if culprit else ''}") from None
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint ({_first_line(exc)})") from None
    except Exception as exc:  # torch raises RuntimeError/OSError/EOFError/... for damaged files
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint ({_first_line(exc)})") from None
    if not isinstance(ckpt, dict) or "model" not in ckpt or "args" not in ckpt:
        found = sorted(map(str, ckpt))[:8] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"{path}: not a {what} checkpoint: expected a dict with 'model' and 'args', "
                              f"found {found}")
    state = ckpt["model"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: not a {what} checkpoint: 'model' is not a state_dict of tensors")
    return ckpt


def checkpoint_arg(args: Any, name: str, default: Any = None) -> Any:
    """Argument ``name`` of a checkpoint's ``args`` (an ``argparse.Namespace`` or a dict)."""
    return args.get(name, default) if isinstance(args, dict) else getattr(args, name, default)


def _read_pth(path: Path) -> tuple[dict[str, torch.Tensor], str]:
    """(state_dict, model string) of an official ``.pth``; tensors are memory-mapped."""
    ckpt = read_pth_dict(path)
    model_str = checkpoint_arg(ckpt["args"], "model")
    if not isinstance(model_str, str):
        raise CheckpointError(f"{path}: not a MASt3R checkpoint: 'args' has no 'model' constructor string")
    return ckpt["model"], model_str


_SAFETENSORS_DTYPES = {"F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16, "F64": torch.float64}


def read_safetensors(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of a ``.safetensors`` file (floating dtypes only), as CPU tensors.

    Format: an 8-byte little-endian header length, a JSON header mapping each name to
    ``{dtype, shape, data_offsets}``, then the raw little-endian data.
    """
    try:
        with open(path, "rb") as f:
            (n,) = struct.unpack("<Q", f.read(8))
            if n > 100_000_000:
                raise ValueError(f"implausible header length {n}")
            header = json.loads(f.read(n))
        data = np.memmap(path, dtype=np.uint8, mode="r", offset=8 + n)
        out = {}
        for name, info in header.items():
            if name == "__metadata__":
                continue
            dtype = _SAFETENSORS_DTYPES.get(info["dtype"])
            if dtype is None:
                raise ValueError(f"tensor {name} has unsupported dtype {info['dtype']}")
            start, end = info["data_offsets"]
            shape = [int(s) for s in info["shape"]]
            nbytes = math.prod(shape) * torch.empty((), dtype=dtype).element_size()
            if end - start != nbytes or end > data.shape[0]:
                raise ValueError(f"tensor {name}: data offsets {start}..{end} do not fit its shape or the file")
            raw = torch.from_numpy(np.array(data[start:end]))
            out[name] = raw.view(dtype).reshape(shape)
        return out
    except (OSError, ValueError, KeyError, TypeError, struct.error, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not a readable safetensors file ({_first_line(exc)})") from None


def _read_hf(weights: Path, config: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(state_dict, constructor kwargs) of the Hugging Face form (``config.json`` + safetensors)."""
    if not config.is_file():
        raise CheckpointError(f"{weights}: no {HF_CONFIG} next to it, so the architecture is unknown")
    try:
        kwargs = json.loads(config.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{config}: not a readable JSON file ({_first_line(exc)})") from None
    if not isinstance(kwargs, dict):
        raise CheckpointError(f"{config}: expected a JSON object of constructor arguments")
    return read_safetensors(weights), kwargs


def _complete_aliases(state: dict[str, torch.Tensor], source: Path) -> dict[str, torch.Tensor]:
    """Fill in whichever of the two names of each DPT scratch conv is missing; check both agree."""
    state = dict(state)
    for h in (1, 2):
        for k in range(4):
            main = f"downstream_head{h}.dpt.scratch.layer_rn.{k}.weight"
            alias = f"downstream_head{h}.dpt.scratch.layer{k + 1}_rn.weight"
            if main in state and alias in state and not torch.equal(state[main], state[alias]):
                raise CheckpointError(f"{source}: {alias} and {main} name the same weights but differ")
            if main in state:
                state.setdefault(alias, state[main])
            elif alias in state:
                state[main] = state[alias]
    return state


def state_dict_problems(expected: dict[str, torch.Tensor], state: dict[str, torch.Tensor]) -> list[str]:
    """What keeps ``state`` from loading strictly into a module whose state_dict is ``expected``:
    missing and unexpected keys, shape mismatches and non-floating tensors, each naming keys."""
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if tuple(expected[k].shape) != tuple(state[k].shape))
    problems = []
    for label, keys in (("missing", missing), ("unexpected", unexpected)):
        if keys:
            problems.append(f"{len(keys)} {label} key(s): {', '.join(keys[:4])}{' ...' if len(keys) > 4 else ''}")
    if wrong:
        k = wrong[0]
        problems.append(f"{len(wrong)} shape mismatch(es), e.g. {k}: file {tuple(state[k].shape)}, "
                        f"architecture {tuple(expected[k].shape)}")
    bad_dtype = [k for k in state if not state[k].is_floating_point()]
    if bad_dtype:
        problems.append(f"non-floating tensor(s): {', '.join(bad_dtype[:4])}")
    return problems


def _assign_weights(model: Mast3r, state: dict[str, torch.Tensor], source: Path) -> None:
    """Strictly assign ``state`` to a meta-device ``model``, with errors that name the keys."""
    state = _complete_aliases(state, source)
    problems = state_dict_problems(model.state_dict(), state)
    if problems:
        raise CheckpointError(f"{source}: weights do not match the architecture in its arguments: "
                              + "; ".join(problems))
    model.load_state_dict(state, strict=True, assign=True)


def load_mast3r(path: str | os.PathLike, device: Optional[torch.device | str] = None,
                precision: str = "auto") -> Mast3r:
    """Build MASt3R from a checkpoint and return it in eval mode, float32 weights on ``device``.

    Args:
        path: the official ``.pth`` (e.g. ``MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth``),
            or the Hugging Face form: a directory with ``config.json`` and ``model.safetensors``,
            or a ``.safetensors`` file with ``config.json`` beside it.
        device: defaults to CUDA when available, else CPU.
        precision: encoder/decoder autocast precision, see ``Mast3r``.

    Raises:
        CheckpointError: a missing file, a file that is not a checkpoint, or another architecture.
    """
    path = Path(path).expanduser()
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if path.is_dir():
        weights = path / HF_WEIGHTS
        if not weights.is_file():
            raise CheckpointError(f"{path}: a directory without {HF_WEIGHTS}; pass the .pth file or a "
                                  f"directory with {HF_CONFIG} and {HF_WEIGHTS}")
        state, kwargs = _read_hf(weights, path / HF_CONFIG)
        source = weights
    elif not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    elif path.suffix == ".safetensors":
        state, kwargs = _read_hf(path, path.with_name(HF_CONFIG))
        source = path
    else:
        state, model_str = _read_pth(path)
        try:
            kwargs = parse_model_string(model_str)
        except ValueError as exc:
            raise CheckpointError(f"{path}: cannot read the model constructor in 'args.model': {exc}") from None
        source = path
    try:
        config = config_from_kwargs(kwargs)
    except ValueError as exc:
        raise CheckpointError(f"{source}: unexpected architecture: {exc}") from None
    with torch.device("meta"):
        model = Mast3r(config, precision=precision)
    _assign_weights(model, state, source)
    return model.to(device=device, dtype=torch.float32).eval()
