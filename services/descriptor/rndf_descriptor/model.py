"""SE(3)-equivariant neural descriptor field: Vector-Neuron PointNet encoder + SDF decoder.

Shapes follow the Vector Neuron convention: a vector feature is (B, C, 3, ...). Rotation
equivariance comes from every encoder layer acting on the channel axis only (never mixing the
xyz axis) and the decoder seeing only rotation-invariant inner products; translation
equivariance from centring the cloud on its mean. Scale is handled by a fixed unit change
(`coord_scale`, metres -> model units) and scale augmentation in training, not by invariance.

The descriptor of a query point is the concatenation of the decoder's hidden activations, each
layer's block L2-normalised so every layer weighs the same.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from rndf_descriptor.density import DEFAULT_POINTS

EPS = 1e-6


@dataclass(frozen=True)
class NDFConfig:
    edge_channels: int = 32
    neighbours: int = 16
    hidden: int = 64
    encoder_blocks: int = 3
    latent: int = 128
    decoder_width: int = 128
    decoder_blocks: int = 4
    coord_scale: float = 10.0  # metres -> model units (our objects are 5-30 cm)
    negative_slope: float = 0.2

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if value <= 0:
                raise ValueError(f"NDFConfig.{name}: must be positive, got {value}")

    @property
    def descriptor_dim(self) -> int:
        return self.decoder_width * (self.decoder_blocks + 1)


class VNLinear(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.randn(c_out, c_in) / c_in**0.5)

    def forward(self, x: Tensor) -> Tensor:  # (B, C_in, 3, ...) -> (B, C_out, 3, ...)
        # one bmm over the flattened trailing axes: an einsum permutes x and back, and `weight @ x`
        # with a weight that requires grad takes a slower path even under no_grad (each ~4x slower)
        flat = x.flatten(2)
        return torch.bmm(self.weight.expand(x.shape[0], -1, -1), flat).view(x.shape[0], -1, *x.shape[2:])


def _xyz_dot(a: Tensor, b: Tensor) -> Tensor:
    """(B, C, 3, ...) x2 -> (B, C, 1, ...) inner products over the xyz axis, as products of its
    three slabs: 2-3x quicker than (a * b).sum(2), which writes the whole product first."""
    return torch.addcmul(torch.addcmul(a[:, :, 0] * b[:, :, 0], a[:, :, 1], b[:, :, 1]), a[:, :, 2], b[:, :, 2]).unsqueeze(2)


class VNLeakyReLU(nn.Module):
    """Leaky ReLU on vectors: the part of x pointing against a learned direction is clipped."""

    def __init__(self, channels: int, negative_slope: float) -> None:
        super().__init__()
        self.direction = VNLinear(channels, channels)
        self.negative_slope = negative_slope

    def forward(self, x: Tensor) -> Tensor:
        d = self.direction(x)
        dot, d_sq = _xyz_dot(x, d), _xyz_dot(d, d)
        # slope * x + (1 - slope) * (x with its part along d removed where dot < 0), with the
        # coefficient formed on the 3x smaller reduced tensor
        return torch.addcmul(x, dot.clamp_max(0) / (d_sq + EPS), d, value=self.negative_slope - 1)


class VNLinearLeakyReLU(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, negative_slope: float) -> None:
        super().__init__(VNLinear(c_in, c_out), VNLeakyReLU(c_out, negative_slope))


class VNResnetBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, negative_slope: float) -> None:
        super().__init__()
        self.act0 = VNLeakyReLU(c_in, negative_slope)
        self.fc0 = VNLinear(c_in, c_out)
        self.act1 = VNLeakyReLU(c_out, negative_slope)
        self.fc1 = VNLinear(c_out, c_out)
        self.shortcut = VNLinear(c_in, c_out) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        return self.shortcut(x) + self.fc1(self.act1(self.fc0(self.act0(x))))


def knn_edges(points: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """(B, N, 3) centred points -> each point's k nearest neighbours minus the point (B, N, k, 3)
    and those edges' cross products with the point (B, N, k, 3).

    With the point itself these are the encoder's local features: without them a VN-PointNet is
    degenerate (every per-point vector stays parallel to its point and their mean over a centred
    cloud is zero)."""
    k = min(k, points.shape[1] - 1)
    dist = torch.cdist(points, points)
    idx = dist.topk(k + 1, largest=False).indices[..., 1:]  # (B, N, k), self excluded
    neighbours = torch.gather(points[:, None].expand(-1, points.shape[1], -1, -1), 2, idx[..., None].expand(-1, -1, -1, 3))
    centre = points[:, :, None].expand_as(neighbours)
    edge = neighbours - centre
    return edge, torch.cross(edge, centre, dim=-1)


def _gram_form(a: Tensor, b: Tensor) -> Tensor:
    """Per channel c, <a_c . f, b_c . f> for combinations a_c, b_c (C, 3) of a triple f = (edge,
    point, edge x point), as coefficients (C, 4) of its Gram entries (|e|^2, |p|^2, |e x p|^2, e.p)."""
    return torch.stack([a[:, 0] * b[:, 0], a[:, 1] * b[:, 1], a[:, 2] * b[:, 2], a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0]], 1)


def _dense(x: Tensor, layer: nn.Linear) -> Tensor:
    """layer(x) for x (..., W_in) as one addmm on a contiguous transposed weight: on CPU about
    20 % quicker than `nn.functional.linear` at the decoder's sizes (its transposed view takes a
    slower path). A frozen weight's transpose is kept until the weight changes (its version)."""
    weight = layer.weight
    if weight.requires_grad:
        weight_t = weight.t().contiguous()
    else:
        key = (weight.data_ptr(), weight._version)
        kept = getattr(layer, "_frozen_transpose", None)
        if kept is None or kept[0] != key:
            kept = (key, weight.t().contiguous())
            layer._frozen_transpose = kept
        weight_t = kept[1]
    out = torch.addmm(layer.bias, x.reshape(-1, x.shape[-1]), weight_t)
    return out.view(*x.shape[:-1], -1)


class VNPointNetEncoder(nn.Module):
    def __init__(self, cfg: NDFConfig) -> None:
        super().__init__()
        s = cfg.negative_slope
        self.k = cfg.neighbours
        self.edge = VNLinearLeakyReLU(3, cfg.edge_channels, s)
        self.lift = VNLinearLeakyReLU(cfg.edge_channels, cfg.hidden, s)
        self.blocks = nn.ModuleList(VNResnetBlock(2 * cfg.hidden, cfg.hidden, s) for _ in range(cfg.encoder_blocks))
        self.out = VNLinear(cfg.hidden, cfg.latent)

    def pooled_edges(self, points: Tensor) -> Tensor:
        """(B, N, 3) centred -> `self.edge` applied to every (edge, point, cross) triple of the
        point's k neighbours, averaged over the neighbours: (B, C, 3, N).

        Each of the layer's vectors, and its leaky-ReLU direction, is a combination of the
        triple's three vectors, so the ReLU's inner products are quadratic forms in the triple's
        Gram matrix (four entries: the cross product is orthogonal to the edge and to the point)
        and the average over neighbours is taken of the triple, not of C vectors: the same
        function, without forming the (B, C, 3, N, k) layer output."""
        edge, cross = knn_edges(points, self.k)
        B, N, k, _ = edge.shape
        w = self.edge[0].weight  # (C, 3) over [edge, point, cross]
        wd = self.edge[1].direction.weight @ w  # the direction's combination
        gram = torch.stack(
            [
                (edge * edge).sum(-1),
                (points * points).sum(-1, keepdim=True).expand(B, N, k),
                (cross * cross).sum(-1),
                (edge * points[:, :, None]).sum(-1),
            ],
            1,
        ).flatten(2)  # (B, 4, N k): |e|^2, |p|^2, |e x p|^2, e.p
        dot, d_sq = torch.matmul(_gram_form(w, wd), gram), torch.matmul(_gram_form(wd, wd), gram)
        coef = ((self.edge[1].negative_slope - 1) * dot.clamp_max(0) / (d_sq + EPS)).view(B, -1, N, k)  # (B, C, N, k)
        # the mean over neighbours of coef * (edge, cross), as one batch of (C, k) @ (k, 6) products
        weighted = torch.matmul(coef.permute(0, 2, 1, 3), torch.cat([edge, cross], -1)) / k  # (B, N, C, 6)
        mean_edge, mean_cross = edge.mean(2), cross.mean(2)  # (B, N, 3)
        out = (
            w[:, 0, None] * mean_edge[:, :, None]
            + w[:, 1, None] * points[:, :, None]
            + w[:, 2, None] * mean_cross[:, :, None]
            + wd[:, 0, None] * weighted[..., :3]
            + wd[:, 1, None] * coef.mean(-1).transpose(1, 2)[..., None] * points[:, :, None]
            + wd[:, 2, None] * weighted[..., 3:]
        )  # (B, N, C, 3)
        return out.permute(0, 2, 3, 1)

    def forward(self, points: Tensor) -> Tensor:  # (B, N, 3) centred -> (B, latent, 3)
        h = self.lift(self.pooled_edges(points))
        for block in self.blocks:
            pooled = h.mean(-1, keepdim=True).expand_as(h)
            h = block(torch.cat([h, pooled], 1))
        return self.out(h.mean(-1))


class InvariantDecoder(nn.Module):
    """SDF from rotation-invariant features of (query, latent); exposes its activations."""

    def __init__(self, cfg: NDFConfig) -> None:
        super().__init__()
        self.z_dir = VNLinear(cfg.latent, cfg.latent)
        self.fc_in = nn.Linear(1 + 2 * cfg.latent, cfg.decoder_width)
        # each block is ReLU, Linear, ReLU, Linear, applied in `features` (the Sequential keeps the
        # weights' names)
        self.blocks = nn.ModuleList(
            nn.Sequential(
                nn.ReLU(), nn.Linear(cfg.decoder_width, cfg.decoder_width), nn.ReLU(), nn.Linear(cfg.decoder_width, cfg.decoder_width)
            )
            for _ in range(cfg.decoder_blocks)
        )
        self.fc_out = nn.Linear(cfg.decoder_width, 1)

    def features(self, z: Tensor, queries: Tensor) -> list[Tensor]:
        """z (B, C, 3), queries (B, T, 3) centred -> per-layer activations, each (B, T, W)."""
        C = z.shape[1]
        q_sq = (queries * queries).sum(-1, keepdim=True)
        # fc_in of [q_sq, q.z_c, z_inv] split by columns: its q.z_c block is W (z q) = (W z) q, a
        # 3 -> W map formed once per cloud (not C dot products and a C -> W layer per query), and
        # the latent's own part is formed once per cloud too
        w = self.fc_in.weight
        z_inv = (z * self.z_dir(z)).sum(-1)
        per_cloud = nn.functional.linear(z_inv, w[:, 1 + C :], self.fc_in.bias)[:, None]
        h = torch.baddbmm(per_cloud + q_sq * w[:, 0], queries, torch.matmul(w[:, 1 : 1 + C], z).transpose(1, 2))
        acts = [h]
        for block in self.blocks:
            h = h + _dense(torch.relu(_dense(torch.relu(h), block[1])), block[3])
            acts.append(h)
        return acts

    def sdf(self, acts: list[Tensor]) -> Tensor:
        return self.fc_out(torch.relu(acts[-1]))[..., 0]


def _layer_scale(activations: Tensor, layers: int) -> Tensor:
    """The factor that makes one layer's block of a descriptor unit-norm / sqrt(layers): every
    layer weighs the same, the whole descriptor has norm 1."""
    return ((activations.norm(dim=-1, keepdim=True) + EPS) * layers**0.5).reciprocal()


@dataclass
class Latent:
    """An encoded cloud: z (B, C, 3) in model units plus the centre (B, 3) in metres."""

    z: Tensor
    centre: Tensor


class NDF(nn.Module):
    def __init__(self, cfg: NDFConfig = NDFConfig(), input_points: int = DEFAULT_POINTS) -> None:
        super().__init__()
        self.cfg = cfg
        # the cloud size it was trained on: every cloud it encodes is density-normalised to it
        self.input_points = input_points
        self.encoder = VNPointNetEncoder(cfg)
        self.decoder = InvariantDecoder(cfg)

    def encode(self, points: Tensor) -> Latent:
        """points (B, N, 3) in metres, density-normalised -> Latent."""
        centre = points.mean(1)
        return Latent(self.encoder((points - centre[:, None]) * self.cfg.coord_scale), centre)

    def encode_best(self, hypotheses: Tensor, fit_points: Tensor, margin: float = 0.15) -> Latent:
        """hypotheses (B, K, P, 3): the whole cloud then K - 1 subsets of it, density-normalised,
        for each of B clouds (`density.cloud_hypotheses`); fit_points (B, M, 3): points of the
        same clouds -> per cloud, the whole cloud's latent unless a subset's surface passes
        closer to its points (mean |SDF| at fit_points) by more than `margin`. A cloud that
        leaves a shape ambiguous (an upright mug seen from 27 deg shows neither floor nor base)
        is sometimes completed wrongly, e.g. upside down, and such a completion fits the cloud's
        own points clearly worse than a right one from a subset (docs/DESIGN.md)."""
        B, K = hypotheses.shape[:2]
        latent = self.encode(hypotheses.flatten(0, 1))
        if K == 1:
            return latent
        residual = self.sdf(latent, fit_points.repeat_interleave(K, 0)).abs().mean(-1).view(B, K)
        lowest, best = residual.min(1)
        best = torch.where(lowest < (1 - margin) * residual[:, 0], best, 0)
        pick = best + torch.arange(B, device=residual.device) * K
        return Latent(latent.z[pick], latent.centre[pick])

    def _activations(self, latent: Latent, queries: Tensor) -> list[Tensor]:
        """queries (B, T, 3) metres -> the decoder's activations, each (B, T, W). A latent of batch
        1 is shared by all B query sets (e.g. a search's starts): they run as one set of B * T."""
        B, T = queries.shape[:2]
        if latent.z.shape[0] == 1 and B > 1:
            queries = queries.reshape(1, B * T, 3)
        acts = self.decoder.features(latent.z, (queries - latent.centre[:, None]) * self.cfg.coord_scale)
        return [a.view(B, T, -1) for a in acts]

    def sdf(self, latent: Latent, queries: Tensor) -> Tensor:
        """queries (B, T, 3) metres -> (B, T) signed distance in metres."""
        return self.decoder.sdf(self._activations(latent, queries)) / self.cfg.coord_scale

    def descriptors(self, latent: Latent, queries: Tensor) -> Tensor:
        """queries (B, T, 3) metres -> (B, T, D) descriptors (D = cfg.descriptor_dim)."""
        layers = torch.stack(self._activations(latent, queries), -2)  # (B, T, L, W)
        return (layers * _layer_scale(layers, layers.shape[-2])).flatten(-2)

    def descriptor_l1(self, latent: Latent, queries: Tensor, target: Tensor) -> Tensor:
        """queries (B, T, 3) metres, target (T, D) -> (B,) mean over the T queries of the L1
        distance between their descriptors and the target's: `descriptors` layer by layer, so
        no (B, T, D) descriptor tensor is formed (on CPU each layer's share stays in cache)."""
        acts = self._activations(latent, queries)
        layers = target.view(target.shape[0], len(acts), -1)
        total = None
        for k, a in enumerate(acts):
            part = torch.addcmul(-layers[:, k], a, _layer_scale(a, len(acts))).abs().sum(-1)
            total = part if total is None else total + part
        return total.mean(-1)

    def forward(self, points: Tensor, queries: Tensor) -> Tensor:
        return self.sdf(self.encode(points), queries)
