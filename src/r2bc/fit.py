"""The only training loop: masked MSE behavior cloning of every model of a Team at once.

Paper section V-A: MSE loss, learning rate 1e-3, minibatches of 256 state-action pairs, trained until the loss
plateaus. The training loss on these small buffers keeps falling long after the policy has stopped improving,
so "plateau" is measured on held-out demonstrations: a fixed ~10% of the demonstrated steps (chosen by a hash
of (seed, episode, step), so a step stays on its side of the split across refits) is never trained on; the
held-out loss is checked every ``check_every`` steps, and a model stops when it has not improved by more than
``rel_tol`` (and at least ``abs_tol``) for ``patience`` checks in a row; it then keeps its best held-out weights. Fits are warm-started
from the current weights (the previous fit), so a refit stops once it has learned what the new round added.

Masked loss: each label element carries a weight (1 = kept, 0 = not). Centralized R2BC masks a joint network's
outputs to the demonstrated agent; a masked output contributes exactly nothing to the loss or its gradient.

Each model's minibatches come from a counter-based hash of (model seed, fit index, step), and each model is
updated and stopped on its own, so a model's result does not depend on which other models share the batch:
fitting 3 seeds together gives the weights of fitting them one at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from r2bc.buffer import Buffers
from r2bc.policies import DECENTRALIZED, EnsembleMLP, Team
from r2bc.randomness import hash_uniform


@dataclass(frozen=True)
class FitSettings:
    batch_size: int = 256
    lr: float = 1e-3
    max_steps: int = 2000
    check_every: int = 20
    patience: int = 2
    rel_tol: float = 0.02
    abs_tol: float = 3e-4
    """An improvement counts only if it beats both rel_tol * best and abs_tol (MSE on actions in [-1, 1]:
    1e-4 is an RMS error of 0.01; the held-out loss keeps creeping down far below what changes behaviour)."""
    holdout: float = 0.1


@dataclass(frozen=True)
class FitReport:
    steps: int
    """Gradient steps taken by the longest-running model."""
    train_loss: torch.Tensor
    """[E] masked MSE of each model's final weights on its training rows."""
    holdout_loss: torch.Tensor
    """[E] the same on its held-out rows."""


@dataclass(frozen=True)
class ModelData:
    """Per-model datasets, padded to a common length. E models; rows padded with weight 0.

    x [E, K, in], y [E, K, out], w [E, K, out] label weights, count [E] real rows per model.
    """

    x: torch.Tensor
    y: torch.Tensor
    w: torch.Tensor
    count: torch.Tensor


def holdout_mask(seeds: list[int], E: int, T: int, fraction: float) -> torch.Tensor:
    """[S, E, T] bool: which demonstrated steps are held out (a fixed function of training seed, episode, step)."""
    s = torch.tensor(seeds, dtype=torch.long)[:, None, None]
    e = torch.arange(E)[None, :, None]
    t = torch.arange(T)[None, None, :]
    return hash_uniform(torch.tensor(0xB00C), s, e, t) < fraction


def model_data(team: Team, buffer: Buffers, holdout: float) -> tuple[ModelData, ModelData]:
    """Split the buffers into each model's (training, held-out) data, labels in the networks' unit box."""
    buffer = Buffers(buffer.obs, team.to_unit(buffer.label), buffer.keep)
    S, E, T, N, O = buffer.obs.shape
    held = holdout_mask(team.seeds, E, T, holdout)[..., None].expand(S, E, T, N)
    train_keep, val_keep = buffer.keep & ~held, buffer.keep & held
    # A model with too few demonstrations to hold any out watches its training loss instead.
    per_model = (1, 2) if team.kind == DECENTRALIZED else (1, 2, 3)
    empty = val_keep.sum(per_model, keepdim=True) == 0
    val_keep = torch.where(empty, train_keep, val_keep)
    return _gather(team, buffer, train_keep), _gather(team, buffer, val_keep)


def _gather(team: Team, buffer: Buffers, keep: torch.Tensor) -> ModelData:
    S, E, T, N, O = buffer.obs.shape
    A = buffer.label.shape[-1]
    real = team.mask if team.mask is not None else torch.ones(N, A, dtype=torch.bool)  # padding enters no loss
    xs, ys, ws = [], [], []
    for s in range(S):
        if team.kind == DECENTRALIZED:
            for n in range(N):
                rows = keep[s, :, :, n]
                xs.append(buffer.obs[s, :, :, n][rows])
                ys.append(buffer.label[s, :, :, n][rows])
                ws.append(real[n].float().expand(int(rows.sum()), A))
        else:
            rows = keep[s].any(-1)  # a step enters a joint model if any agent's label is kept
            xs.append(buffer.obs[s][rows].reshape(-1, N * O))
            weight = keep[s][rows].float()[..., None].expand(-1, N, A)
            if team.mask is None:
                ys.append(buffer.label[s][rows].reshape(-1, N * A))
                ws.append(weight.reshape(-1, N * A))
            else:  # the joint output: each agent's real actions, concatenated
                ys.append(buffer.label[s][rows][:, real])
                ws.append(weight[:, real])
    count = torch.tensor([len(x) for x in xs])
    K = max(1, int(count.max()))

    def pad(ts):
        return torch.stack([torch.cat([t, t.new_zeros(K - len(t), t.shape[-1])]) for t in ts])

    return ModelData(pad(xs), pad(ys), pad(ws), count)


def masked_mse(pred: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Per-model mean squared error over kept label elements: [E, K, D] -> [E]."""
    return (w * (pred - y) ** 2).sum((1, 2)) / w.sum((1, 2)).clamp(min=1.0)


def fit(team: Team, buffer: Buffers, settings: FitSettings = FitSettings(), fit_index: int = 0,
        device: str = "cpu") -> FitReport:
    """Train every model of ``team`` on its buffer until its held-out loss plateaus (warm start).

    ``device``: where the training runs (``cuda`` on a GPU); the team's networks are back on the CPU after."""
    return fit_many([(team, buffer, fit_index)], settings, device)[0]


def fit_many(jobs: list[tuple[Team, Buffers, int]], settings: FitSettings = FitSettings(),
             device: str = "cpu") -> list[FitReport]:
    """``fit`` of several teams (team, buffer, fit index) with networks of one shape as one ensemble: every
    model's minibatches, steps and stopping are its own, so each team ends where ``fit`` alone takes it."""
    if len({tuple(team.net.sizes) for team, _, _ in jobs}) != 1:
        raise ValueError("fit_many needs teams whose networks have one shape")
    data = [model_data(team, buffer, settings.holdout) for team, buffer, _ in jobs]
    train, val = (_to(_joined([d[k] for d in data]), device) for k in (0, 1))
    net = EnsembleMLP.joined([team.net for team, _, _ in jobs]).to(device)
    seeds = [seed for team, _, _ in jobs for seed in team.model_seeds]
    fit_index = torch.tensor([i for team, _, i in jobs for _ in team.model_seeds], device=device)
    report = _fit(net, seeds, fit_index, train, val, settings, device)
    reports, start = [], 0
    with torch.no_grad():
        for team, _, _ in jobs:
            team.net.to("cpu")  # (the same module as ``net`` for one team)
            end = start + team.net.n_models
            for mine, joined in zip(team.net.parameters(), net.parameters()):
                mine.copy_(joined[start:end].cpu())
            reports.append(FitReport(report.steps, report.train_loss[start:end], report.holdout_loss[start:end]))
            start = end
    return reports


def _joined(parts: list[ModelData]) -> ModelData:
    """Several teams' model data as one: models concatenated, rows padded to the longest."""
    if len(parts) == 1:
        return parts[0]
    K = max(p.x.shape[1] for p in parts)
    pad = lambda t: torch.cat([t, t.new_zeros(t.shape[0], K - t.shape[1], t.shape[2])], 1)
    return ModelData(*(torch.cat([pad(getattr(p, k)) for p in parts]) for k in ("x", "y", "w")),
                     torch.cat([p.count for p in parts]))


def _to(data: ModelData, device: str) -> ModelData:
    return ModelData(data.x.to(device), data.y.to(device), data.w.to(device), data.count.to(device))


def _fit(net, model_seeds: list[int], fit_index: torch.Tensor, train: ModelData, val: ModelData,
         settings: FitSettings, device: str) -> FitReport:
    params = list(net.parameters())  # weights then biases, each [E, ...]
    n_layers = len(net.weights)
    E = net.n_models
    active = train.count > 0
    model_seeds = torch.tensor(model_seeds, dtype=torch.long, device=device)[:, None]
    fit_index = fit_index[:, None]
    j = torch.arange(settings.batch_size, device=device)[None, :]
    counts = train.count.clamp(min=1)[:, None]

    # Adam, written out so that each model is updated, and stopped, on its own. The active set changes only at
    # a check, so each block of ``check_every`` steps gathers the active models' weights and Adam moments once,
    # runs on that compact ensemble, and writes them back before the check: a stopped model costs nothing more.
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    m1 = [torch.zeros_like(p) for p in params]
    m2 = [torch.zeros_like(p) for p in params]
    best = _val_loss(net, val)
    best_params = [p.detach().clone() for p in params]
    bad_checks = torch.zeros(E, dtype=torch.long, device=device)
    step = 0
    while step < settings.max_steps and active.any():
        ids = active.nonzero().squeeze(1)
        everyone = len(ids) == E
        block = torch.arange(step, min(step + settings.check_every, settings.max_steps), device=device)
        # the block's minibatches at once: the same numbers as step by step (a hash of (model, fit, step, row))
        u = hash_uniform(model_seeds[ids][None], fit_index[ids][None], block[:, None, None], j[None])
        idx = (u * counts[ids][None]).long()  # [steps, active models, batch]
        rows = ids[None, :, None]
        xb, yb, wb = train.x[rows, idx], train.y[rows, idx], train.w[rows, idx]
        if everyone:
            w, a1, a2 = params, m1, m2
        else:
            w = [p.detach()[ids].requires_grad_() for p in params]
            a1, a2 = [a[ids] for a in m1], [a[ids] for a in m2]
        for b in range(len(block)):
            pred = net.forward_with(w[:n_layers], w[n_layers:], xb[b])
            loss = masked_mse(pred, yb[b], wb[b])
            grads = torch.autograd.grad(loss.sum(), w)
            step += 1
            with torch.no_grad():
                torch._foreach_mul_(a1, beta1)
                torch._foreach_add_(a1, grads, alpha=1 - beta1)
                torch._foreach_mul_(a2, beta2)
                torch._foreach_addcmul_(a2, grads, grads, value=1 - beta2)
                denom = torch._foreach_div(a2, 1 - beta2**step)
                torch._foreach_sqrt_(denom)
                torch._foreach_add_(denom, eps)
                torch._foreach_addcdiv_(w, a1, denom, value=-settings.lr / (1 - beta1**step))
        if not everyone:
            with torch.no_grad():
                for full, part in zip(params + m1 + m2, w + a1 + a2):
                    full[ids] = part
        if step % settings.check_every == 0:
            current = _val_loss(net, val)
            improved = active & (current < best - torch.clamp(best * settings.rel_tol, min=settings.abs_tol))
            with torch.no_grad():
                for p, bp in zip(params, best_params):
                    bp.copy_(torch.where(improved.view(-1, *([1] * (p.dim() - 1))), p, bp))
            best = torch.where(improved, current, best)
            bad_checks = torch.where(improved, 0, bad_checks + active.long())
            active &= bad_checks < settings.patience
    with torch.no_grad():  # every model ends on its best held-out weights
        for p, bp in zip(params, best_params):
            p.copy_(bp)
    return FitReport(step, _val_loss(net, train).cpu(), best.cpu())


@torch.no_grad()
def _val_loss(net, data: ModelData) -> torch.Tensor:
    return masked_mse(net(data.x), data.y, data.w)
