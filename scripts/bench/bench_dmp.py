"""Benchmark of the DMP with per-episode weights: forward, and forward + backward.

One batch of B hitting DMPs, each with its own shape weights, goal, goal velocity and time
constant (what an upper-level policy samples), on a grid of T steps for D joints. Timed, in the
same run and with the same inputs:

(a) ``DMP.trajectory`` (closed-form unforced part + tabulated forced responses);
(b) the same ODE integrated by a semi-implicit Euler loop over the time steps, vectorised over
    the batch and joints, backward by autograd through the loop (the textbook method);
(c) MP_PyTorch's ``DMP`` (the same loop in a published package), when it is installed
    (``pip install --no-deps mp_pytorch``; it is not a dependency of torchreps).

"Backward" is the gradient of a scalar of positions and velocities with respect to the weights,
goals, goal velocities and time constants. (b) also reports its largest deviation from (a)
relative to the range of the positions: the Euler loop's discretisation error, which (a) does
not have. The last line is one JSON object ``{"bench": "dmp", ...}``.

    python scripts/bench/bench_dmp.py                  # B = 64, T = 501, D = 7
    python scripts/bench/bench_dmp.py --threads 1 --device cuda
"""

from __future__ import annotations

import dataclasses
import json
import time

import torch
import tyro

from torchreps.primitives import DMP


@dataclasses.dataclass
class Args:
    batch: int = 64
    """B, episodes"""
    steps: int = 501
    """T, grid points"""
    dofs: int = 7
    """D, joints"""
    basis: int = 25
    """basis functions per joint"""
    duration: float = 1.0
    """nominal movement duration [s] (the grid spans it)"""
    threads: int = 2
    """torch intra-op threads"""
    repeats: int = 20
    """timed calls per path (median and minimum reported)"""
    device: str = "cpu"
    seed: int = 0


def inputs(args: Args, dmp: DMP) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(args.seed)
    kw = {"generator": g, "dtype": torch.float64}
    b, d = args.batch, args.dofs
    out = {
        "start": 0.3 * torch.randn(b, d, **kw),
        "goal": 0.5 + 0.3 * torch.randn(b, d, **kw),
        "goal_vel": 0.5 * torch.randn(b, d, **kw),
        "tau": 0.9 + 0.2 * torch.rand(b, **kw),
        "weights": 50.0 * torch.randn(b, d, args.basis, **kw),
    }
    return {k: v.to(dmp.device) for k, v in out.items()}


def ours(dmp: DMP, x: dict) -> tuple[torch.Tensor, torch.Tensor]:
    pos, vel, _ = dmp.trajectory(
        x["start"],
        torch.zeros_like(x["start"]),
        x["goal"],
        x["goal_vel"],
        x["tau"],
        x["weights"],
        acceleration=False,
    )
    return pos, vel


def euler(dmp: DMP, x: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The module's ODE, τ ż = α_z (β_z (g_m − y) + τ ġ − z) + f(x), τ ẏ = z, by semi-implicit
    Euler on the grid (z first, then y with the new z), braking with g frozen after T."""
    T = (x["tau"] * dmp.duration)[:, None]  # B x 1, seconds
    t = dmp.times  # grid
    phase = torch.exp(-dmp.alpha_x * t / T)  # B x T
    forcing = dmp.basis(phase) @ x["weights"].transpose(-1, -2)  # B x T x D
    y, z = x["start"], torch.zeros_like(x["start"])
    goal, goal_vel = x["goal"], x["goal_vel"]
    az, bz, dt = dmp.alpha_z, dmp.beta_z, dmp.dt
    pos, vel = [y], [z / T]
    for k in range(dmp.n_steps - 1):
        moving = (t[k] < T).to(y.dtype)  # B x 1
        g_m = goal - moving * goal_vel * (T - t[k])
        z = z + dt / T * (az * (bz * (g_m - y) + moving * T * goal_vel - z) + forcing[:, k])
        y = y + dt / T * z
        pos.append(y)
        vel.append(z / T)
    return torch.stack(pos, 1), torch.stack(vel, 1)


def mp_pytorch_path(args: Args, dmp: DMP, x: dict):
    """MP_PyTorch's DMP on the same sizes (its own parametrisation: weights and goal per
    episode, one fixed time constant), or None when the package is missing."""
    try:
        from mp_pytorch.mp import MPFactory
    except ImportError:
        return None
    config = {
        "mp_type": "dmp",
        "num_dof": args.dofs,
        "tau": dmp.duration,
        "mp_args": {
            "num_basis": args.basis,
            "basis_bandwidth_factor": 2,
            "num_basis_outside": 0,
            "alpha": dmp.alpha_z,
            "alpha_phase": dmp.alpha_x,
        },
        "dtype": torch.float64,
        "device": dmp.device,
    }
    mp = MPFactory.init_mp(**config)
    times = dmp.times.expand(args.batch, -1)
    params = torch.cat([x["weights"], x["goal"][..., None]], -1).reshape(args.batch, -1)
    init_time = torch.zeros(args.batch, dtype=torch.float64, device=dmp.device)
    zeros = torch.zeros_like(x["start"])

    def run(p):
        mp.update_inputs(
            times=times, params=p, init_time=init_time, init_pos=x["start"], init_vel=zeros
        )
        traj = mp.get_trajs(get_pos=True, get_vel=True)
        return traj["pos"], traj["vel"]

    return run, params


def timed(fn, repeats: int, device: torch.device) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2], times[0]


def main(args: Args) -> dict:
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    dt = args.duration / (args.steps - 1)
    dmp = DMP(args.dofs, args.basis, args.duration, dt, device=device)
    x = inputs(args, dmp)

    def with_grad(path):
        def run():
            leaves = {k: v.clone().requires_grad_() for k, v in x.items()}
            pos, vel = path(dmp, leaves)
            (pos.square().sum() + vel.square().sum()).backward()

        return run

    paths = {
        "ours": (lambda: ours(dmp, x), with_grad(ours)),
        "euler": (lambda: euler(dmp, x), with_grad(euler)),
    }
    mp = mp_pytorch_path(args, dmp, x)
    if mp is not None:
        run, params = mp

        def mp_backward():
            p = params.clone().requires_grad_()
            pos, vel = run(p)
            (pos.square().sum() + vel.square().sum()).backward()

        paths["mp_pytorch"] = (lambda: run(params), mp_backward)

    with torch.no_grad():
        pos_a, _ = ours(dmp, x)
        pos_b, _ = euler(dmp, x)
    scale = float((pos_a.amax(1) - pos_a.amin(1)).max())
    euler_error = float((pos_b - pos_a).abs().max()) / scale

    figures = {"bench": "dmp", "batch": args.batch, "steps": dmp.n_steps, "dofs": args.dofs}
    figures |= {"basis": args.basis, "threads": args.threads, "device": str(device)}
    print(
        f"DMP, per-episode weights, goal, goal velocity and τ: B = {args.batch}, "
        f"T = {dmp.n_steps}, D = {args.dofs}, {args.basis} basis functions, "
        f"{args.threads} thread(s), {device}, float64"
    )
    print(f"{'path':<14} {'forward ms':>11} {'(min)':>8} {'fwd + bwd ms':>13} {'(min)':>8}")
    for name, (forward, backward) in paths.items():
        with torch.no_grad():
            fwd = timed(forward, args.repeats, device)
        both = timed(backward, args.repeats, device)
        figures |= {
            f"{name}_forward_ms": round(fwd[0] * 1e3, 3),
            f"{name}_forward_min_ms": round(fwd[1] * 1e3, 3),
            f"{name}_backward_ms": round(both[0] * 1e3, 3),
            f"{name}_backward_min_ms": round(both[1] * 1e3, 3),
        }
        print(
            f"{name:<14} {fwd[0] * 1e3:>11.2f} {fwd[1] * 1e3:>8.2f} "
            f"{both[0] * 1e3:>13.2f} {both[1] * 1e3:>8.2f}"
        )
    for name in paths:
        if name != "ours":
            for kind in ("forward", "backward"):
                ratio = figures[f"{name}_{kind}_ms"] / figures[f"ours_{kind}_ms"]
                figures[f"{name}_over_ours_{kind}"] = round(ratio, 2)
            print(
                f"{name} / ours: forward {figures[f'{name}_over_ours_forward']:.1f}x, "
                f"forward + backward {figures[f'{name}_over_ours_backward']:.1f}x (medians)"
            )
    if mp is None:
        print("mp_pytorch not installed (pip install --no-deps mp_pytorch): row skipped")
    figures["euler_max_error_relative"] = float(f"{euler_error:.3g}")
    print(f"Euler loop's largest deviation from ours: {euler_error:.2e} of the position range")
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main(tyro.cli(Args))
