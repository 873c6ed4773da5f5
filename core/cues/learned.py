"""Learned cues: a small convolutional network loaded from a weights file (safe loading only).

:class:`PlaneCueNet` is a tiny U-Net (two down- and two up-sampling stages, ``width`` channels at
full resolution) from RGB + depth to ``1 + embedding_dim`` channels: a planar logit and a per-pixel
plane embedding. Training it is not part of this package; here are the network, the weights file
format and the provider (docs/METHOD.md, Cues).

Weights file (``torch.save`` of a plain dict, read back with ``torch.load(..., weights_only=True)``,
which refuses anything but tensors and plain containers)::

    {"format": "airplanes-plane-cues", "version": 1,
     "config": {"in_channels": 4, "width": 16, "embedding_dim": 3},
     "state_dict": {<PlaneCueNet parameter name>: tensor, ...}}

Input channels: RGB in [0, 1] and depth / ``depth_scale`` (3 m), 0 where invalid. Normals come
from the depth (:mod:`core.cues.normals`) as for every provider.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import AirPlanesError
from .base import PlaneCues, check_inputs
from .normals import normals_from_depth

FORMAT = "airplanes-plane-cues"
VERSION = 1
DEFAULT_CONFIG = {"in_channels": 4, "width": 16, "embedding_dim": 3}


class WeightsError(AirPlanesError):
    """A cue-network weights file is missing, unsafe, unreadable or does not fit the network."""


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.ReLU(inplace=True))


class PlaneCueNet(nn.Module):
    """Tiny U-Net: (B, in_channels, H, W) -> (B, 1 + embedding_dim, H, W) (H, W multiples of 4)."""

    def __init__(self, in_channels: int = 4, width: int = 16, embedding_dim: int = 3):
        super().__init__()
        w = int(width)
        self.config = {"in_channels": int(in_channels), "width": w,
                       "embedding_dim": int(embedding_dim)}
        self.enc1 = _block(in_channels, w)
        self.enc2 = _block(w, 2 * w)
        self.enc3 = _block(2 * w, 4 * w)
        self.dec2 = _block(4 * w + 2 * w, 2 * w)
        self.dec1 = _block(2 * w + w, w)
        self.head = nn.Conv2d(w, 1 + embedding_dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.enc1(x)
        e2 = self.enc2(F.max_pool2d(e1, 2))
        e3 = self.enc3(F.max_pool2d(e2, 2))
        d2 = self.dec2(torch.cat([F.interpolate(e3, scale_factor=2.0, mode="nearest"), e2], 1))
        d1 = self.dec1(torch.cat([F.interpolate(d2, scale_factor=2.0, mode="nearest"), e1], 1))
        return self.head(d1)


def save_weights(model: PlaneCueNet, path: str | Path) -> Path:
    """Write ``model`` in the weights file format above."""
    path = Path(path)
    torch.save({"format": FORMAT, "version": VERSION, "config": dict(model.config),
                "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}}, path)
    return path


def load_weights(path: str | Path, map_location: str = "cpu") -> PlaneCueNet:
    """Build a :class:`PlaneCueNet` from a weights file; :class:`WeightsError` says what is
    wrong."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"cue-network weights file not found: {path}")
    try:
        blob = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- unsafe pickles, corrupt or non-torch files
        raise WeightsError(f"{path}: cannot be read as a safe (weights_only) torch weights file: "
                           f"{type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    if not isinstance(blob, dict):
        raise WeightsError(f"{path}: expected a dict with format/version/config/state_dict, "
                           f"got {type(blob).__name__}")
    missing = [k for k in ("format", "version", "config", "state_dict") if k not in blob]
    if missing:
        raise WeightsError(f"{path}: not an AirPlanes cue-network weights file "
                           f"(missing keys: {', '.join(missing)})")
    if blob["format"] != FORMAT:
        raise WeightsError(f"{path}: format is {blob['format']!r}, expected {FORMAT!r}")
    if blob["version"] != VERSION:
        raise WeightsError(f"{path}: weights file version {blob['version']!r} is not supported "
                           f"(expected {VERSION})")
    config = blob["config"]
    if not isinstance(config, dict) or set(config) - set(DEFAULT_CONFIG):
        raise WeightsError(f"{path}: config must be a dict with keys among "
                           f"{sorted(DEFAULT_CONFIG)}, got {config!r}")
    cfg = {**DEFAULT_CONFIG, **config}
    try:
        model = PlaneCueNet(**{k: int(v) for k, v in cfg.items()})
    except (TypeError, ValueError) as exc:
        raise WeightsError(f"{path}: bad network config {config!r}: {exc}") from None
    state = blob["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise WeightsError(f"{path}: state_dict must map parameter names to tensors")
    expected = model.state_dict()
    lost = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if lost or extra:
        parts = []
        if lost:
            parts.append(f"missing {', '.join(lost[:6])}{' ...' if len(lost) > 6 else ''}")
        if extra:
            parts.append(f"unexpected {', '.join(extra[:6])}{' ...' if len(extra) > 6 else ''}")
        raise WeightsError(f"{path}: state_dict does not match the network with config {cfg}: "
                           + "; ".join(parts))
    for k, v in expected.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise WeightsError(f"{path}: tensor {k!r} has shape {tuple(state[k].shape)} but the "
                               f"network with config {cfg} needs {tuple(v.shape)}")
    model.load_state_dict(state)
    model.eval()
    return model


class LearnedCues:
    """Provider running :class:`PlaneCueNet` (``LearnedCues.from_file(path)`` or from a model)."""

    name = "learned"

    def __init__(self, model: PlaneCueNet, device: str = "cpu", depth_scale: float = 3.0,
                 normal_window: int = 7, normal_step: int = 3):
        if model.config["in_channels"] != 4:
            raise WeightsError(f"the learned provider feeds RGB + depth (4 channels); the network "
                               f"takes {model.config['in_channels']}")
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.depth_scale = float(depth_scale)
        self.normal_window = normal_window
        self.normal_step = normal_step

    @property
    def embedding_dim(self) -> int:
        return int(self.model.config["embedding_dim"])

    @classmethod
    def from_file(cls, path: str | Path, device: str = "cpu", **kw) -> LearnedCues:
        return cls(load_weights(path), device=device, **kw)

    def __call__(self, color, depth, K, index: int | None = None) -> PlaneCues:
        color, depth, K = check_inputs(color, depth, K)
        h, w = depth.shape
        x = np.concatenate([color, (depth / self.depth_scale)[..., None]], axis=-1)
        t = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None].to(self.device)
        ph, pw = (-h) % 4, (-w) % 4
        if ph or pw:
            t = F.pad(t, (0, pw, 0, ph), mode="replicate")
        with torch.inference_mode():
            out = self.model(t)[0, :, :h, :w].float().cpu().numpy()
        has_depth = depth > 0
        prob = (1.0 / (1.0 + np.exp(-out[0]))).astype(np.float32)
        prob[~has_depth] = 0
        emb = np.ascontiguousarray(out[1:].transpose(1, 2, 0), dtype=np.float32)
        normals, nvalid = normals_from_depth(depth, K, self.normal_window, self.normal_step)
        return PlaneCues(planar_prob=prob, embedding=emb, normals=normals, valid=nvalid & has_depth)
