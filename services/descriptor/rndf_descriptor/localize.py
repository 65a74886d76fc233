"""Batched multi-start pose localisation against a target pose descriptor (R-NDF eq. 4-6).

Find T = (R, t) such that the field's descriptors at T @ X (X: query points in the reference
frame) match the target descriptors Z: minimise mean_i |f(T x_i | cloud) - z_i|_1.

Fast by design, not by hardware:
  * the cloud's latent is computed once and shared by every start;
  * many starts are screened forward-only with a few query points (rotations spread over SO(3),
    translations that put the query points' centre on the cloud), and only the best few are
    refined with Adam on all query points, all in one batch;
  * refinement stops early once no start improves, and a few damped Gauss-Newton steps on the
    six pose parameters then finish what Adam roughly found (`polish_steps`): Adam needs tens
    of steps to settle the last millimetres, Gauss-Newton a handful.
The reference settings (10 random starts x 500 points x 650 Adam steps at lr 1e-2) are the same
function with screening off: `LocalizeConfig.reference()`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import Tensor

from rndf_descriptor.model import NDF, Latent


@dataclass(frozen=True)
class LocalizeConfig:
    screen_starts: int = 512  # candidates scored forward-only (0: no screening)
    screen_points: int = 16
    screen_keep: int = 64  # starts screened on the second half of the points (the first half's best)
    refine_starts: int = 4  # best candidates refined by gradient descent
    refine_points: int = 64
    steps: int = 3  # Adam steps: a rough descent, Gauss-Newton finishes it
    lr: float = 3e-2
    patience: int = 10  # early stop after this many steps without a 1e-4 relative improvement
    polish_steps: int = 3  # damped Gauss-Newton steps after Adam (0: none)
    upright_starts: float = 0.5  # fraction of starts turned about z only: objects mostly stand upright
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("screen_points", "screen_keep", "refine_starts", "refine_points", "steps", "patience"):
            if getattr(self, name) < 1:
                raise ValueError(f"LocalizeConfig.{name}: must be at least 1, got {getattr(self, name)}")
        if self.screen_starts < 0 or self.lr <= 0 or self.polish_steps < 0:
            raise ValueError("LocalizeConfig.screen_starts and polish_steps must be >= 0, lr > 0")
        if not 0.0 <= self.upright_starts <= 1.0:
            raise ValueError(f"LocalizeConfig.upright_starts: a fraction in [0, 1], got {self.upright_starts}")

    @classmethod
    def reference(cls) -> LocalizeConfig:
        """The reference R-NDF settings: 10 random starts, 500 points, 650 Adam steps, lr 1e-2."""
        return cls(
            screen_starts=0, refine_starts=10, refine_points=500, steps=650, lr=1e-2, patience=650, upright_starts=0.0, polish_steps=0
        )


@dataclass
class LocalizeResult:
    poses: np.ndarray  # (S, 4, 4), best first
    losses: np.ndarray  # (S,)
    timings: dict[str, float]
    steps_run: int


def _skew_exp(w: Tensor) -> Tensor:
    """Rodrigues: (B, 3) axis-angle -> (B, 3, 3)."""
    theta = w.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    k = w / theta
    K = torch.zeros(w.shape[0], 3, 3, dtype=w.dtype, device=w.device)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(1, 2)
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand_as(K)
    return eye + s * K + (1 - c) * (K @ K)


FD_STEP_M = 5e-4  # finite-difference step of the descriptor field's Jacobian (the field is smooth)


def _field_and_jacobian(model: NDF, latent: Latent, points: Tensor) -> tuple[Tensor, Tensor]:
    """points (S, T, 3) -> descriptors (S, T, D) and their Jacobian in the point, transposed
    (S, T, 3, D), by forward differences: one batched forward pass, no graph."""
    S = points.shape[0]
    shifted = torch.cat([points] + [points + FD_STEP_M * torch.eye(3, device=points.device)[k] for k in range(3)])
    desc = model.descriptors(latent, shifted).view(4, S, *points.shape[1:2], -1)
    return desc[0], ((desc[1:] - desc[0]) / FD_STEP_M).permute(1, 2, 0, 3).contiguous()


@torch.no_grad()
def _polish(model: NDF, latent: Latent, X: Tensor, Z: Tensor, R: Tensor, t: Tensor, steps: int) -> tuple[Tensor, Tensor, Tensor]:
    """Levenberg-Marquardt on the descriptor residuals' squares, over a turn w about the query
    points' centre and a shift d: p' = exp(w) (p - c) + c + d. A start keeps its best pose by
    the L1 loss that ranks starts. X (T, 3), Z (T, D), R (S, 3, 3), t (S, 3) -> R, t, L1 loss (S,)."""
    S = R.shape[0]
    damping = torch.full((S,), 1e-2, device=R.device)
    best_R, best_t, best_loss = R.clone(), t.clone(), torch.full((S,), float("inf"), device=R.device)
    best_r = best_G = None  # residuals and Jacobian at each start's best pose
    for step_index in range(steps + 1):
        p = torch.einsum("sij,tj->sti", R, X) + t[:, None]
        last = step_index == steps
        if last:  # the last poses need only their loss, not the field's Jacobian
            loss = model.descriptor_l1(latent, p, Z)
        else:
            f, G = _field_and_jacobian(model, latent, p)
            r = f - Z[None]
            loss = r.abs().sum(-1).mean(-1)
        better = loss < best_loss
        damping = torch.where(better, damping / 3, damping * 4)
        best_R[better], best_t[better], best_loss[better] = R[better], t[better], loss[better]
        if last:
            break
        if best_r is None:
            best_r, best_G = r, G
        else:
            best_r[better], best_G[better] = r[better], G[better]
        # from the best pose so far (a worse step is retaken with more damping)
        R, t = best_R.clone(), best_t.clone()
        p = torch.einsum("sij,tj->sti", R, X) + t[:, None]
        c = p.mean(1, keepdim=True)
        q = p - c
        A = torch.zeros(*q.shape[:2], 3, 6, device=R.device)  # dp / (w, d)
        A[..., 0, 1], A[..., 0, 2], A[..., 1, 2] = q[..., 2], -q[..., 1], q[..., 0]
        A[..., 1, 0], A[..., 2, 0], A[..., 2, 1] = -q[..., 2], q[..., 1], -q[..., 0]
        A[..., :, 3:] = torch.eye(3, device=R.device)
        # J = G A per point; J^T J and J^T r through G's 3 x 3 Gram matrix, never forming the
        # (S, T, D, 6) J
        At = A.transpose(-1, -2)
        H = (At @ (best_G @ best_G.transpose(-1, -2)) @ A).sum(1)
        g = (At @ (best_G @ best_r[..., None]))[..., 0].sum(1)
        H = H + damping[:, None, None] * torch.diag_embed(torch.diagonal(H, dim1=1, dim2=2) + 1e-9)
        step = -torch.linalg.solve(H, g)
        turn = _skew_exp(step[:, :3])
        R = turn @ R
        t = torch.einsum("sij,sj->si", turn, t - c[:, 0]) + c[:, 0] + step[:, 3:]
    return best_R, best_t, best_loss


def _initial_poses(
    cloud: np.ndarray, query_centre: np.ndarray, n: int, rng: np.random.Generator, reference: np.ndarray | None, upright: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Start rotations (n, 3, 3) and translations (n, 3): a fraction `upright` of the rotations
    turn about z only (the query frame and the object both upright, as on a table), the rest
    are uniform over SO(3) (any pose)."""
    if reference is not None:
        # near a given pose: small rotations and shifts around it, the first start exactly on it
        noise = Rotation.from_rotvec(rng.normal(0, 0.25, (n, 3)))
        R = (noise * Rotation.from_matrix(reference[:3, :3])).as_matrix()
        R[0] = reference[:3, :3]
        t = reference[:3, 3] + rng.normal(0, 0.02, (n, 3))
        t[0] = reference[:3, 3]
        return R, t
    R = Rotation.random(n, random_state=rng).as_matrix()
    n_up = round(upright * n)
    R[:n_up] = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi, (n_up, 1))).as_matrix()
    lo, hi = cloud.min(0), cloud.max(0)
    spot = rng.uniform(lo, hi, (n, 3)) * 0.5 + cloud.mean(0) * 0.5
    t = spot - R @ query_centre
    return R, t


def localize(
    model: NDF,
    latent: Latent,
    cloud: np.ndarray,
    query_points: np.ndarray,
    target: np.ndarray,
    cfg: LocalizeConfig = LocalizeConfig(),
    reference: np.ndarray | None = None,
) -> LocalizeResult:
    """Every refined start's pose (4x4, maps reference-frame points into the cloud's frame) and
    loss, best first. `latent` must be `model.encode` of `cloud` (already density-normalised)."""
    timings: dict[str, float] = {}
    device = latent.z.device
    rng = np.random.default_rng(cfg.seed)
    X = torch.as_tensor(query_points, dtype=torch.float32, device=device)
    Z = torch.as_tensor(target, dtype=torch.float32, device=device)
    query_centre = query_points.mean(0)
    start = time.perf_counter()
    n_candidates = max(cfg.screen_starts, cfg.refine_starts)
    R0, t0 = _initial_poses(cloud, query_centre, n_candidates, rng, reference, cfg.upright_starts)
    if cfg.screen_starts > 0 and cfg.screen_starts > cfg.refine_starts:
        idx = rng.choice(len(X), min(cfg.screen_points, len(X)), replace=False)
        Rt = torch.as_tensor(R0, dtype=torch.float32, device=device)
        tt = torch.as_tensor(t0, dtype=torch.float32, device=device)

        def screened(which: Tensor, points: np.ndarray) -> Tensor:  # summed loss of starts `which` at `points`
            with torch.no_grad():
                pts = torch.einsum("sij,tj->sti", Rt[which], X[points]) + tt[which, None]
                return torch.cat([model.descriptor_l1(latent, chunk, Z[points]) for chunk in pts.split(128)]) * len(points)

        # on half the points first; the other half only for the starts that lead after the first
        # (a start among the best few on all points is almost always among the best eighth on half)
        half, every = len(idx) // 2, torch.arange(len(R0), device=device)
        keep = min(len(R0), max(cfg.screen_keep, cfg.refine_starts)) if half else len(R0)
        first = screened(every, idx[:half]) if half else torch.zeros(len(R0), device=device)
        lead = first.argsort()[:keep]
        scores = first[lead] + screened(lead, idx[half:])
        best = lead[scores.argsort()[: cfg.refine_starts]].cpu().numpy()
        R0, t0 = R0[best], t0[best]
    timings["screen_s"] = time.perf_counter() - start

    start = time.perf_counter()
    n_points = min(cfg.refine_points, len(X))
    base_R = torch.as_tensor(R0, dtype=torch.float32, device=device)
    w = torch.zeros(len(R0), 3, device=device, requires_grad=True)
    t = torch.as_tensor(t0, dtype=torch.float32, device=device).clone().requires_grad_(True)
    opt = torch.optim.Adam([w, t], lr=cfg.lr)
    best_loss = torch.full((len(R0),), float("inf"), device=device)
    best_R, best_t = base_R.clone(), t.detach().clone()
    stale, steps = 0, 0  # steps: how many were run (early stopping)
    # one fixed subset of query points, so losses of successive steps compare (early stopping)
    idx = torch.as_tensor(rng.choice(len(X), n_points, replace=False), device=device)
    while steps < cfg.steps:
        steps += 1
        R = _skew_exp(w) @ base_R
        pts = torch.einsum("sij,tj->sti", R, X[idx]) + t[:, None]
        loss = model.descriptor_l1(latent, pts, Z[idx])
        with torch.no_grad():
            improved = loss < best_loss * (1 - 1e-4)
            best_loss = torch.where(improved, loss, best_loss)
            best_R[improved], best_t[improved] = R[improved], t[improved]
            stale = 0 if bool(improved.any()) else stale + 1
        if stale >= cfg.patience:
            break
        opt.zero_grad()
        loss.sum().backward()
        opt.step()
    timings["refine_s"] = time.perf_counter() - start
    if cfg.polish_steps:
        start = time.perf_counter()
        best_R, best_t, best_loss = _polish(model, latent, X[idx], Z[idx], best_R.detach(), best_t.detach(), cfg.polish_steps)
        timings["polish_s"] = time.perf_counter() - start
    order = best_loss.argsort().cpu().numpy()
    poses = np.tile(np.eye(4), (len(order), 1, 1))
    poses[:, :3, :3] = best_R.detach().cpu().numpy()[order]
    poses[:, :3, 3] = best_t.detach().cpu().numpy()[order]
    # re-orthonormalise: float32 products drift a little from SO(3)
    U, _, Vt = np.linalg.svd(poses[:, :3, :3])
    poses[:, :3, :3] = U @ Vt
    return LocalizeResult(poses, best_loss.detach().cpu().numpy()[order].astype(np.float64), timings, steps)
