"""A cost function as an ONNX file: ``offroad-irl export RUN --out DIR --format onnx``.

The network alone (``CostNet``: the training statistics' normalisation inside, five
convolutions, softplus), for a robot runtime that loads ONNX without this toolkit:

- input ``features``: (B, C, H, W) float32, the channels in ``config.json``'s ``channels``
  order, as a dataset stores them (not normalised; label channels 1 inside, 0 outside);
  batch, height and width are free (the network is fully convolutional, so a window of any
  size, a whole drive's map included, gives its cost map);
- output ``cost``: (B, H, W) float32, the cost of each cell (> 0), the same as
  ``offroad-irl plan`` computes.

``config.json`` beside it holds what a runtime needs besides the graph: the channels, the
normalisation (mean and std per channel, also inside the graph), the lattice the cost was
learned for, the training config and where the weights came from. The exporter is torch's
(``torch.onnx.export`` with ``dynamo=True``, which needs onnx and onnxscript); the file is
checked with onnxruntime against torch on a window of the checkpoint's channels before it
is kept (``check_onnx``). The three are the ``deploy`` extra (``pip install -e .[deploy]``).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from offroad_data.atomic import atomic_write
from offroad_irl import __version__
from offroad_irl.checkpoints import CONFIG, chosen_checkpoint, net_from_checkpoint
from offroad_irl.errors import OffroadIrlError

ONNX_FILE = "cost.onnx"
OPSET = 18
# onnxruntime against torch: both sum the same float32 products of each convolution in
# their own order; over five layers of at most 32 * 25 products the rounding is of order
# 1e-6 of the cost (measured 2e-7 absolute on costs near 3), so 1e-5 relative to the
# largest cost leaves a margin of about ten
TOLERANCE = 1e-5


def _deps() -> tuple[Any, Any]:
    try:
        import onnx
        import onnxruntime
    except ImportError as err:
        raise OffroadIrlError(f"--format onnx needs onnx, onnxscript and onnxruntime "
                              f"({err.name} is missing): pip install -e '.[deploy]'") from err
    return onnx, onnxruntime


def export_onnx(run: str | Path, out: str | Path, *, overwrite: bool = False
                ) -> dict[str, Any]:
    """Write RUN's chosen checkpoint (best.pt, else the last; or an exported cost function's
    checkpoint.pt) as ``out/cost.onnx`` with ``out/config.json``; returns the config."""
    onnx, _ = _deps()
    out = Path(out)
    src, state = chosen_checkpoint(run)
    if (out / ONNX_FILE).exists() and not overwrite:
        raise OffroadIrlError(f"{out} already holds an ONNX cost function; pass --overwrite "
                              "to replace it")
    net = net_from_checkpoint(state, torch.device("cpu"))
    channels = list(state["channels"])
    example = torch.zeros(2, len(channels), 32, 32)
    dyn = torch.export.Dim.DYNAMIC
    with tempfile.TemporaryDirectory() as tmp:
        staged = Path(tmp) / ONNX_FILE
        try:
            program = torch.onnx.export(net, (example,), input_names=["features"],
                                        output_names=["cost"], opset_version=OPSET,
                                        dynamic_shapes={"features": {0: dyn, 2: dyn, 3: dyn}},
                                        dynamo=True, verbose=False)
            program.save(str(staged))
        except ImportError as err:  # onnxscript, which torch's exporter imports
            raise OffroadIrlError(f"--format onnx needs onnxscript ({err.name} is missing): "
                                  "pip install -e '.[deploy]'") from err
        onnx.checker.check_model(str(staged))
        worst = check_onnx(staged, net, len(channels))
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(out / ONNX_FILE, staged.read_bytes())
    meta = {"format": "onnx", "file": ONNX_FILE, "opset": OPSET,
            "input": {"name": "features", "shape": ["batch", len(channels), "height", "width"],
                      "dtype": "float32", "channels": channels,
                      "normalisation": "inside the graph: (x - mean) / max(std, 1e-6)"},
            "output": {"name": "cost", "shape": ["batch", "height", "width"],
                       "dtype": "float32", "meaning": "cost of each cell, > 0"},
            "mean": [float(v) for v in state["model"]["mean"]],
            "std": [float(v) for v in state["model"]["std"]],
            "channels": channels, "lattice": state["lattice"]["name"],
            "lattice_tables": state["lattice"],  # what a planner on this cost plans with
            # cells of context each side that a cell's cost depends on (a tiled map's margin)
            "halo": receptive_halo(net),
            "train": state["config"], "step": int(state["step"]), "from": str(src),
            "check": {"max_abs_difference": worst, "tolerance": TOLERANCE},
            "tool": f"offroad-irl {__version__}"}
    atomic_write(out / CONFIG, json.dumps(meta, indent=2) + "\n")
    return meta


def receptive_halo(net: torch.nn.Module) -> int:
    """The cells of context each side of a cell that its cost depends on: the sum of the
    convolutions' kernel radii (each pads by its radius, so the map keeps its size)."""
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    return int(sum((m.kernel_size[0] - 1) // 2 * m.dilation[0] for m in convs))


def onnx_costs(path: str | Path, features: np.ndarray) -> np.ndarray:
    """The cost (B, H, W) of features (B, C, H, W) by onnxruntime from an ONNX file."""
    _, ort = _deps()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(["cost"], {"features": np.ascontiguousarray(features, np.float32)})[0]


def check_onnx(path: str | Path, net: torch.nn.Module, channels: int, *, seed: int = 0
               ) -> float:
    """The largest difference between onnxruntime's and torch's costs on two random windows
    of two sizes (a square one and an oblong one, so that a graph fixed to one size fails);
    raises where it exceeds ``TOLERANCE`` times the largest cost."""
    gen = torch.Generator().manual_seed(seed)
    worst = 0.0
    for shape in ((1, channels, 100, 100), (2, channels, 48, 160)):
        x = torch.randn(*shape, generator=gen)
        with torch.no_grad():
            want = net(x).numpy()
        got = onnx_costs(path, x.numpy())
        if got.shape != want.shape:
            raise OffroadIrlError(f"{path}: onnxruntime gives a cost of shape {got.shape} "
                                  f"for features {tuple(shape)}, torch {want.shape}")
        diff = float(np.abs(got - want).max())
        if diff > TOLERANCE * max(1.0, float(np.abs(want).max())):
            raise OffroadIrlError(f"{path}: onnxruntime's cost differs from torch's by {diff:.3g}"
                                  f" on a {shape[2]} x {shape[3]} window")
        worst = max(worst, diff)
    return worst
