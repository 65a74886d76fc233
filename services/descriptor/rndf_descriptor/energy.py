"""The pair energy (R-NDF eq. 8): a learned energy of B's pose relative to A, and the gradient
refinement of B's pose on it.

    E(T) = mean_i  g( f_A(T p_i | cloud A),  f_B(p_i | cloud B) )

p_i are B's points (farthest-point subset), f_A is A's descriptor field where B's points land
under the candidate pose T, f_B is B's own (pose-invariant) descriptor of each point, and g a
small MLP. Composition sums several such terms (one per relation, each against its own A) and
can add a clearance term: the fraction of B's points within 5 mm of an A's surface by A's own SDF.
Refinement also reports each final pose's penetration: the fraction of B's points more than 2 mm
inside any A by A's SDF, which the solver uses to rank poses that put B through A last.

Training (per task, from its demos) is by unrolled gradient descent: B's final cloud is moved
away by a random rigid perturbation (up to 5 cm, 15 deg about B's centroid), `unroll` descent
steps with learned step sizes are taken on E, and the loss is the Chamfer distance between the
refined and the demonstrated cloud, so a symmetric B (a bowl turned about its axis) is not
penalised. A ranking term (poses from the demonstrated one to one turned anywhere, their energies
in the order of their Chamfer distances, by a margin) lets the energy also choose among a
search's candidates: descent alone never sees an upside-down bowl or a bottle tilted by 35 deg
and scored them no worse than the right pose. Clouds are augmented every step: skew (a random
near-identity linear map applied to the pair), per-point noise, and occlusion (points behind a
random plane dropped). Refinement takes as many steps as training unrolls.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import Tensor, nn

from rndf_descriptor.density import cloud_hypotheses, fit_points, normalize_density
from rndf_descriptor.localize import _skew_exp
from rndf_descriptor.model import NDF, Latent


@dataclass(frozen=True)
class EnergyConfig:
    hidden: int = 64
    points: int = 64  # B's points the energy averages over
    train_steps: int = 300
    batch: int = 4
    unroll: int = 5
    lr: float = 2e-3
    max_shift_m: float = 0.05
    max_angle_deg: float = 15.0
    noise_m: float = 0.002
    skew: float = 0.05
    occlusion: float = 0.3  # at most this fraction of a cloud is cut away
    augmentations: int = 8  # augmented copies of each demo, encoded once
    ranking: float = 0.01  # weight of the ranking term against gross errors (the Chamfer loss, in metres, is ~0.02)
    margin: float = 1.0  # energy units per centimetre of Chamfer gap between ranked poses
    refine_steps: int = 5  # as many as the training unrolls: further, the descent leaves what it learnt
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("hidden", "points", "train_steps", "batch", "unroll", "refine_steps", "augmentations"):
            if getattr(self, name) < 1:
                raise ValueError(f"EnergyConfig.{name}: must be at least 1, got {getattr(self, name)}")


class PairEnergy(nn.Module):
    def __init__(self, descriptor_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(2 * descriptor_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, 1)
        )
        # learned step sizes of the descent (rotation in rad, translation in m), as logs
        self.log_step = nn.Parameter(torch.tensor([np.log(0.05), np.log(0.01)], dtype=torch.float32))

    def forward(self, desc_A: Tensor, desc_B: Tensor) -> Tensor:
        """desc_A (S, M, D) at B's moved points, desc_B (M, D) -> (S,) energy."""
        # the first layer of [desc_A, desc_B] split by columns: B's part is the same for every pose
        first, D = self.net[0], desc_A.shape[-1]
        h = nn.functional.linear(desc_A, first.weight[:, :D]) + nn.functional.linear(desc_B, first.weight[:, D:], first.bias)
        return self.net[1:](h)[..., 0].mean(-1)

    def flat(self) -> np.ndarray:
        return torch.nn.utils.parameters_to_vector(self.parameters()).detach().cpu().numpy().astype(np.float32)

    @classmethod
    def from_flat(cls, descriptor_dim: int, hidden: int, flat: np.ndarray, device: torch.device | str = "cpu") -> PairEnergy:
        energy = cls(descriptor_dim, hidden)
        expected = sum(p.numel() for p in energy.parameters())
        if flat.shape != (expected,):
            raise ValueError(
                f"parameters: {flat.shape[0] if flat.ndim == 1 else flat.shape} values, an energy of hidden size {hidden} has {expected}"
            )
        torch.nn.utils.vector_to_parameters(torch.as_tensor(flat, dtype=torch.float32), energy.parameters())
        return energy.to(device).eval()


@dataclass
class Term:
    """One A that B's pose is judged against: its NDF and latent, and optionally a learned energy."""

    model: NDF
    latent: Latent
    energy: PairEnergy | None
    desc_B: Tensor | None  # B's own descriptors at its points, in the energy's model (None: collision only)
    weight: float = 1.0


def _moved(points: Tensor, w: Tensor, t: Tensor, centre: Tensor) -> Tensor:
    """points (S, M, 3) each rotated by exp(w_s) about its centre_s (S, 1, 3) and shifted by t_s."""
    return torch.einsum("sij,smj->smi", _skew_exp(w), points - centre) + centre + t[:, None]


CLEARANCE_M = 0.005
# deeper than this inside A by A's SDF a point of B is through A, not touching it (the SDF's
# error near the surface is 1.4-2.4 mm, docs/RESULTS.md)
PENETRATION_M = 0.002
MAX_STEP_RAD = 0.05  # one descent step turns B by at most ~3 deg ...
MAX_STEP_M = 0.01  # ... and moves it by at most 1 cm


def _bounded(step: Tensor, limit: float) -> Tensor:
    """(S, 3) steps scaled down where longer than `limit` (smoothly differentiable for training)."""
    norm = step.norm(dim=-1, keepdim=True)
    return step * (limit / torch.maximum(norm, torch.full_like(norm, limit)))


def total_energy(terms: list[Term], points: Tensor, collision_weight: float) -> Tensor:
    """points (S, M, 3) of B -> (S,) summed energy of every term plus the collision penalty."""
    S = points.shape[0]
    total = torch.zeros(S, device=points.device)
    for term in terms:
        if term.energy is not None:
            total = total + term.weight * term.energy(term.model.descriptors(term.latent, points), term.desc_B)
        if collision_weight > 0:
            # thin walls make depth inside A tiny: penalise B's points within a clearance band
            # of A's surface instead (0: none in it, 1: all on or inside A)
            closeness = (CLEARANCE_M - term.model.sdf(term.latent, points)).clamp_min(0.0) / CLEARANCE_M
            total = total + collision_weight * closeness.clamp_max(1.0).mean(-1)
    return total


def penetration(terms: list[Term], points: Tensor) -> Tensor:
    """points (S, M, 3) of B -> (S,) the fraction of them deeper than PENETRATION_M inside any term's A."""
    inside = torch.zeros(points.shape[:2], dtype=torch.bool, device=points.device)
    for term in terms:
        inside |= term.model.sdf(term.latent, points) < -PENETRATION_M
    return inside.float().mean(-1)


def descend(terms: list[Term], energy_steps: PairEnergy | None, points: Tensor, steps: int, collision_weight: float, create_graph: bool):
    """Gradient descent on the pose of B's points (S, M, 3) -> (w, t, centre, energies per step)."""
    S = points.shape[0]
    centre = points.mean(1, keepdim=True)
    w = torch.zeros(S, 3, device=points.device, requires_grad=True)
    t = torch.zeros(S, 3, device=points.device, requires_grad=True)
    step_rot, step_trans = energy_steps.log_step.exp() if energy_steps is not None else torch.tensor([0.05, 0.01], device=points.device)
    history = []
    for _ in range(steps):
        e = total_energy(terms, _moved(points, w, t, centre), collision_weight)
        history.append(e)
        gw, gt = torch.autograd.grad(e.sum(), (w, t), create_graph=create_graph)
        w = w - _bounded(step_rot * gw, MAX_STEP_RAD)
        t = t - _bounded(step_trans * gt, MAX_STEP_M)
        if not create_graph:
            w, t = w.detach().requires_grad_(True), t.detach().requires_grad_(True)
    return w, t, centre, history


def _chamfer(a: Tensor, b: Tensor) -> Tensor:
    d = torch.cdist(a, b)
    return d.min(-1).values.mean(-1) + d.min(-2).values.mean(-1)


def _augment(A: np.ndarray, B: np.ndarray, cfg: EnergyConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The pair skewed together (relation kept), then each cloud noised and partly occluded."""
    centre = A.mean(0)
    L = np.eye(3) + rng.uniform(-cfg.skew, cfg.skew, (3, 3))
    out = []
    for cloud in (A, B):
        c = (cloud - centre) @ L.T + centre + rng.normal(0, cfg.noise_m, cloud.shape)
        normal = Rotation.random(random_state=rng).apply([0, 0, 1.0])
        proj = (c - c.mean(0)) @ normal
        cut = np.quantile(proj, 1 - rng.uniform(0, cfg.occlusion))
        out.append(c[proj <= cut])
    return out[0], out[1]


def _perturbation(cfg: EnergyConfig, rng: np.random.Generator, max_angle_deg: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    axis = Rotation.random(random_state=rng).apply([0, 0, 1.0])
    R = Rotation.from_rotvec(axis * np.deg2rad(rng.uniform(0, max_angle_deg or cfg.max_angle_deg))).as_matrix()
    direction = rng.normal(size=3)
    return R, direction / np.linalg.norm(direction) * rng.uniform(0, cfg.max_shift_m)


def _device(model: NDF) -> torch.device:
    return next(model.parameters()).device


def _encode(model: NDF, cloud: np.ndarray, hypotheses: int) -> Latent:
    """As the descriptor service encodes a cloud (`DescriptorCore.prepare`, `NDF.encode_best`)."""
    inputs, fit_points = (torch.from_numpy(a)[None].to(_device(model)) for a in cloud_hypotheses(cloud, model.input_points, hypotheses))
    return model.encode_best(inputs, fit_points)


RANKING_ANGLES_DEG = (0.0, 15.0, 45.0, 180.0)  # how far the ranked poses are turned: truth, near, tilted, any
RANKING_MIN_GAP_M = 0.005  # pairs whose Chamfer distances differ less are not ranked


def _ranked_poses(term: Term, truth: Tensor, rng: np.random.Generator, perturbed) -> tuple[Tensor, Tensor, Tensor]:
    """The demonstrated pose, a near one, a tilted one and one turned anywhere (upside down...):
    (their energies (P,), Chamfer gaps (P, P), > 0 where pose i is closer to the demonstrated
    cloud than pose j, and which pairs are ranked: gaps above RANKING_MIN_GAP_M). A multi-start
    search hands the energy candidates 15-180 deg apart to choose from, so it must rank there
    too, not only descend near the truth; Chamfer keeps a symmetric B's harmless turns about its
    axis unpenalised."""
    poses = torch.stack([truth if a == 0 else perturbed(truth, rng, max_angle_deg=a) for a in RANKING_ANGLES_DEG])
    chamfer = _chamfer(poses, truth[None].expand_as(poses))
    gap = chamfer[None, :] - chamfer[:, None]
    return total_energy([term], poses, 0.0), gap, gap > RANKING_MIN_GAP_M


def _ranking_loss(energies: Tensor, gap: Tensor, ranked: Tensor, margin: float) -> Tensor:
    """Energies in the order of the poses' Chamfer distances, by a margin in energy units per
    centimetre of Chamfer gap."""
    violation = energies[:, None] - energies[None, :] + margin * gap / 0.01
    return torch.nn.functional.softplus(violation)[ranked].mean() if bool(ranked.any()) else energies.sum() * 0


def _ranking_agreement(energies: Tensor, ranked: Tensor) -> float:
    """The fraction of ranked pairs whose energies are in order."""
    return float(((energies[:, None] < energies[None, :]) & ranked).sum() / ranked.sum().clamp_min(1))


def train_energy(
    model_A: NDF, model_B: NDF, pairs: list[tuple[np.ndarray, np.ndarray]], cfg: EnergyConfig = EnergyConfig(), hypotheses: int = 1
) -> tuple[PairEnergy, dict[str, float]]:
    """pairs: (cloud A, cloud B in its demonstrated final pose), same frame. -> energy, figures
    (Chamfer to the demonstrated cloud before and after refinement, on fresh perturbations of
    the un-augmented demos, mm)."""
    if not pairs:
        raise ValueError("pairs: at least one demonstration is needed")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    energy = PairEnergy(model_A.cfg.descriptor_dim, cfg.hidden).to(_device(model_A))
    opt = torch.optim.Adam(energy.parameters(), lr=cfg.lr)
    for p in (*model_A.parameters(), *model_B.parameters()):
        p.requires_grad_(False)

    def encoded(A: np.ndarray, B: np.ndarray, rng: np.random.Generator) -> tuple[Term, Tensor]:
        with torch.no_grad():
            latent_A = _encode(model_A, A, hypotheses)
            latent_B = _encode(model_B, B, hypotheses)
            pts_B = torch.from_numpy(normalize_density(B, cfg.points, seed=int(rng.integers(2**31)))).to(_device(model_B))
            desc_B = model_B.descriptors(latent_B, pts_B[None])[0]
        return Term(model_A, latent_A, energy, desc_B), pts_B

    def perturbed(pts_B: Tensor, rng: np.random.Generator, max_angle_deg: float | None = None) -> Tensor:
        R, t = _perturbation(cfg, rng, max_angle_deg)
        pts = pts_B.cpu().numpy()
        c = pts.mean(0)
        return torch.from_numpy(((pts - c) @ R.T + c + t).astype(np.float32)).to(pts_B.device)

    # encoding is the costly part: a pool of augmented copies of every demo, encoded once
    pool = [encoded(*_augment(A, B, cfg, rng), rng) for A, B in pairs for _ in range(cfg.augmentations)]
    held_out = [encoded(A, B, rng) for A, B in pairs]

    def run(term: Term, truth: Tensor, start: Tensor, steps: int, create_graph: bool) -> Tensor:
        w, t, centre, _ = descend([term], energy, start[None], steps, 0.0, create_graph)
        refined = _moved(start[None], w, t, centre)
        return _chamfer(refined, truth[None])[0]

    started = time.time()
    from tqdm import tqdm

    for _ in tqdm(range(cfg.train_steps), desc="train energy", mininterval=10):
        loss = torch.zeros(())
        for _ in range(cfg.batch):
            term, truth = pool[int(rng.integers(len(pool)))]
            loss = loss + run(term, truth, perturbed(truth, rng), cfg.unroll, True) / cfg.batch
            loss = loss + cfg.ranking * _ranking_loss(*_ranked_poses(term, truth, rng, perturbed), cfg.margin) / cfg.batch
        opt.zero_grad()
        loss.backward()
        opt.step()
    check = np.random.default_rng(cfg.seed + 1)
    before, after, ranked, agreement = [], [], [], []
    for k in range(16):
        term, truth = held_out[k % len(held_out)]
        start = perturbed(truth, check)
        before.append(float(_chamfer(start[None], truth[None])[0]))
        after.append(float(run(term, truth, start, cfg.refine_steps, False).detach()))
        with torch.no_grad():
            pair = total_energy([term], torch.stack([truth, perturbed(truth, check, max_angle_deg=180.0)]), 0.0)
            energies, _, ranked_pairs = _ranked_poses(term, truth, check, perturbed)
            agreement.append(_ranking_agreement(energies, ranked_pairs))
        ranked.append(float(pair[0] < pair[1]))
    energy.eval()
    return energy, {
        "chamfer_perturbed_mm": 1000 * float(np.mean(before)),
        "chamfer_refined_mm": 1000 * float(np.mean(after)),
        "ranks_truth_first": float(np.mean(ranked)),  # demonstrated pose below a grossly wrong one
        "ranking_agreement": float(np.mean(agreement)),  # pairs of poses ordered by energy as by Chamfer
        "train_s": time.time() - started,
        "train_steps": float(cfg.train_steps),  # a re-teach (the eval's ablations) fits its energy as long
    }


def _posed(poses: np.ndarray, points: Tensor) -> Tensor:
    """poses (S, 4, 4), points (M, 3) -> (S, M, 3): the points moved by each pose."""
    P = torch.as_tensor(poses, dtype=torch.float32, device=points.device)
    return torch.einsum("sij,mj->smi", P[:, :3, :3], points) + P[:, None, :3, 3]


def refine(
    terms: list[Term],
    model_B: NDF,
    latent_B: Latent,
    points_B: np.ndarray,
    poses: np.ndarray,
    collision_weight: float,
    steps: int,
    n_points: int = 64,
    penetration_points: Tensor | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate poses (S, 4, 4) of B (start -> final) refined on the summed energy ->
    (poses, energies, penetration), in the order of `poses`. Each candidate's descent is its
    own, so parts of a set refined apart (at once) give what the whole set gives. `points_B`:
    B's cloud in its start pose, `latent_B` its encoding; each learned term gets B's own
    descriptors at the points the energy sums over. Penetration is measured at
    `penetration_points` of B's start cloud (default: its `density.fit_points`, the points its
    latent hypotheses are scored at)."""
    device = latent_B.z.device
    pts = torch.from_numpy(normalize_density(points_B, n_points)).to(device)
    with torch.no_grad():
        desc_B = model_B.descriptors(latent_B, pts[None])[0]
    terms = [Term(t.model, t.latent, t.energy, desc_B if t.energy is not None else None, t.weight) for t in terms]
    steps_from = next((t.energy for t in terms if t.energy is not None), None)
    if steps_from is None and collision_weight == 0:
        steps = 0  # nothing to descend on: the poses are only judged (energy 0, penetration)
    if penetration_points is None:
        penetration_points = torch.from_numpy(fit_points(points_B)).to(device)
    start = _posed(poses, pts)
    w, t, centre, _ = descend(terms, steps_from, start, steps, collision_weight, False)
    with torch.no_grad():
        R = _skew_exp(w)
        final = total_energy(terms, _moved(start, w, t, centre), collision_weight).cpu().numpy()
    # the refinement moves B's points by x -> R (x - c) + c + t, i.e. a world-frame delta
    Rn, tn, cn = R.detach().cpu().numpy(), t.detach().cpu().numpy(), centre[:, 0].detach().cpu().numpy()
    delta = np.tile(np.eye(4), (len(poses), 1, 1))
    delta[:, :3, :3] = Rn
    delta[:, :3, 3] = cn - np.einsum("sij,sj->si", Rn, cn) + tn
    out = delta @ poses
    U, _, Vt = np.linalg.svd(out[:, :3, :3])
    out[:, :3, :3] = U @ Vt
    with torch.no_grad():
        through = penetration(terms, _posed(out, penetration_points)).cpu().numpy()
    return out, final.astype(np.float64), through.astype(np.float64)
