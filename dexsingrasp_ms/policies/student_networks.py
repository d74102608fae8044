"""Student policies for teacher -> student distillation (pure ``torch.nn``, no environment imports).

The student observes a 275-D vector laid out as :data:`STUDENT_GROUPS` (robot state, previous action, object-cloud
centroid, hand-to-cloud distances, time encoding and the 128-D frozen :class:`PointNetEncoder` feature) and outputs
a 22-D action. Two architectures share the same interface (input normaliser buffers, ``set_normalizer`` and a
``config`` dict of constructor kwargs for checkpoints):

* :class:`StudentMLP` - ELU MLP (1024, 1024, 512, 512).
* :class:`StudentTransformer` - one token per observation group, a small pre-norm transformer encoder, mean-pooled
  tokens and an MLP head (UniGraspTransformer style).

:func:`build_student` builds either by name.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

STUDENT_GROUPS: OrderedDict[str, slice] = OrderedDict()
_start = 0
for _name, _size in (
    ("robot", 72),
    ("prev_action", 22),
    ("cloud_centroid", 3),
    ("hand_cloud_dist", 21),
    ("time", 29),
    ("visual", 128),
):
    STUDENT_GROUPS[_name] = slice(_start, _start + _size)
    _start += _size
STUDENT_DIM = 275
assert _start == STUDENT_DIM, "STUDENT_GROUPS must tile 0..STUDENT_DIM"
del _start, _name, _size

ACT_DIM = 22


class _Normalized(nn.Module):
    """Base class: ``obs_mean`` / ``obs_std`` buffers (default 0 / 1), applied as ``(x - mean) / std``."""

    def _init_normalizer(self, obs_dim: int) -> None:
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))

    @torch.no_grad()
    def set_normalizer(self, mean: Tensor, std: Tensor, eps: float = 1e-6) -> None:
        """Set the input normaliser; ``std`` is clamped at ``eps`` so constant features do not blow up."""
        mean = torch.as_tensor(mean, dtype=self.obs_mean.dtype).reshape(-1)
        std = torch.as_tensor(std, dtype=self.obs_std.dtype).reshape(-1)
        if mean.shape != self.obs_mean.shape or std.shape != self.obs_std.shape:
            raise ValueError(f"normaliser must have shape {tuple(self.obs_mean.shape)}, got {mean.shape}, {std.shape}")
        self.obs_mean.copy_(mean)
        self.obs_std.copy_(std.clamp_min(eps))

    #: normalised inputs are clipped to +-NORM_CLIP: a feature that was (nearly) constant in the
    #: teacher data must not blow up when the student's own states drift off it
    NORM_CLIP = 5.0

    def normalize(self, obs: Tensor) -> Tensor:
        return ((obs - self.obs_mean) / self.obs_std).clamp(-self.NORM_CLIP, self.NORM_CLIP)


class StudentMLP(_Normalized):
    """``obs (..., obs_dim) -> action (..., act_dim)``: normaliser, ELU MLP, linear output."""

    def __init__(
        self, obs_dim: int = STUDENT_DIM, act_dim: int = ACT_DIM, hidden: Sequence[int] = (1024, 1024, 512, 512)
    ):
        super().__init__()
        self.config = dict(obs_dim=int(obs_dim), act_dim=int(act_dim), hidden=tuple(int(h) for h in hidden))
        self._init_normalizer(obs_dim)
        layers: list[nn.Module] = []
        dims = [obs_dim, *hidden]
        for i in range(len(hidden)):
            layers += [nn.Linear(dims[i], dims[i + 1]), nn.ELU()]
        layers.append(nn.Linear(dims[-1], act_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(self.normalize(obs))


def _group_ranges(groups: Mapping[str, slice | Sequence[int]] | None) -> OrderedDict[str, tuple[int, int]]:
    """Groups as ``name -> (start, stop)`` (slices or pairs accepted; stored as pairs so configs stay plain data)."""
    groups = STUDENT_GROUPS if groups is None else groups
    out: OrderedDict[str, tuple[int, int]] = OrderedDict()
    for name, g in groups.items():
        start, stop = (g.start, g.stop) if isinstance(g, slice) else tuple(g)
        if start is None or stop is None or not 0 <= start < stop:
            raise ValueError(f"group {name!r} has an invalid range {g!r}")
        out[name] = (int(start), int(stop))
    return out


class StudentTransformer(_Normalized):
    """Per-group token transformer: ``obs (..., obs_dim) -> action (..., act_dim)``.

    Each observation group (default :data:`STUDENT_GROUPS`) is linearly projected to one ``d_model`` token and a
    learned per-group embedding is added. The tokens go through a pre-norm ``nn.TransformerEncoder`` (final
    LayerNorm, dropout 0), are **mean-pooled** (no CLS token) and an ELU MLP head (d_model -> head_hidden -> act_dim)
    gives the action. Leading dims of the input are flattened internally, so (B, 275) and (B, T, 275) both work
    (every step is encoded independently; tokens are groups, not time steps).
    """

    def __init__(
        self,
        obs_dim: int = STUDENT_DIM,
        act_dim: int = ACT_DIM,
        groups: Mapping[str, slice | Sequence[int]] | None = None,
        d_model: int = 128,
        num_layers: int = 2,
        nhead: int = 4,
        dim_feedforward: int = 256,
        head_hidden: int = 256,
    ):
        super().__init__()
        ranges = _group_ranges(groups)
        if max(stop for _, stop in ranges.values()) > obs_dim:
            raise ValueError(f"groups {dict(ranges)} exceed obs_dim={obs_dim}")
        self.config = dict(
            obs_dim=int(obs_dim),
            act_dim=int(act_dim),
            groups=dict(ranges),
            d_model=int(d_model),
            num_layers=int(num_layers),
            nhead=int(nhead),
            dim_feedforward=int(dim_feedforward),
            head_hidden=int(head_hidden),
        )
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self._init_normalizer(obs_dim)
        self.group_names = list(ranges)
        self.group_slices = [slice(a, b) for a, b in ranges.values()]
        self.proj = nn.ModuleList(nn.Linear(s.stop - s.start, d_model) for s in self.group_slices)
        self.group_embed = nn.Parameter(torch.randn(len(self.group_slices), d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(
            d_model, nhead, dim_feedforward=dim_feedforward, dropout=0.0, batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(
            layer, num_layers=num_layers, norm=nn.LayerNorm(d_model), enable_nested_tensor=False
        )
        self.head = nn.Sequential(nn.Linear(d_model, head_hidden), nn.ELU(), nn.Linear(head_hidden, act_dim))

    def forward(self, obs: Tensor) -> Tensor:
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"StudentTransformer expects (..., {self.obs_dim}) observations, got {tuple(obs.shape)}")
        lead = obs.shape[:-1]
        x = self.normalize(obs.reshape(-1, self.obs_dim))
        tokens = torch.stack([p(x[:, s]) for p, s in zip(self.proj, self.group_slices, strict=True)], dim=1)
        h = self.encoder(tokens + self.group_embed)  # (B, G, d_model)
        return self.head(h.mean(dim=1)).reshape(*lead, self.act_dim)


STUDENTS: dict[str, type[nn.Module]] = {"mlp": StudentMLP, "transformer": StudentTransformer}


def build_student(kind: str, **kwargs) -> nn.Module:
    """``build_student("mlp" | "transformer", **constructor_kwargs)``; e.g. ``build_student(kind, **model.config)``."""
    if kind not in STUDENTS:
        raise ValueError(f"unknown student kind {kind!r}; expected one of {sorted(STUDENTS)}")
    return STUDENTS[kind](**kwargs)
