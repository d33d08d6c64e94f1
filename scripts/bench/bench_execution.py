"""Benchmark of the lower level: ω -> DMP -> controls -> batched MuJoCo rollout.

Same model, same batch and same controls for all three execution paths:

(a) the project's path: ``ParamLayout.split`` -> ``DMP.trajectory`` -> ``Executor.run``
    (limit checks, control building, ``mujoco.rollout`` on a persistent pool, tensors out);
(b) raw ``mujoco.rollout`` on precomputed controls (same pool size, persistent MjData);
(c) a per-episode Python ``mj_step`` loop recording what rollout returns (full physics state
    and sensordata) after every step.

(a) is also split, in the same calls, into the time inside ``mujoco.rollout`` and the rest; their
ratio is the overhead figure that the rollout threads' scheduling noise does not blur.

Also (b1): the same raw rollout on the calling thread only. ``c / b1`` is the cost of the Python
loop per physics step relative to MuJoCo's own loop, ``b1 / b`` the speed-up of two threads on
this machine; their product bounds ``c / a`` (since ``a >= b``).

Each on two models: the arm alone (``arm_spec()``) and a hockey-like scene built here (arm +
stick + table + two free pucks, i.e. with contacts). Plus the DMP alone (B = 1024, T = 1000,
D = 7) and forward kinematics of 100k configurations.
Prints a table and, last, one JSON line ``{"bench": "execution", ...}``.

Run: ``python scripts/bench/bench_execution.py`` (``--help`` for the options).
"""

from __future__ import annotations

import dataclasses
import json
import time

import mujoco
import numpy as np
import torch
import tyro
from mujoco import rollout as mj_rollout

from torchreps.envs.sim.arm import HOME, VELOCITY_LIMITS, Kinematics, arm_spec
from torchreps.envs.sim.execution import Executor
from torchreps.primitives import DMP, ParamLayout


@dataclasses.dataclass
class Args:
    episodes: int = 64
    """episodes per batch for the execution paths"""
    steps: int = 1000
    """physics steps per episode (the DMP grid has steps + 1 points)"""
    threads: int = 2
    """rollout threads for (a) and (b)"""
    repeats: int = 5
    """timed repetitions (the median is reported)"""
    dmp_batch: int = 1024
    """batch of the DMP-alone timing"""
    dmp_steps: int = 1000
    """time steps of the DMP-alone timing"""
    fk_configs: int = 100_000
    """configurations of the FK timing"""
    device: str = "cpu"
    """torch device of the DMP-alone and FK timings"""
    torch_threads: int = 2
    """torch intra-op threads during (a)-(c) (the DMP and the checks run between rollouts, not
    during them, so they may use every core; measured: no effect on the rollout's own time)"""
    dmp_threads: int = 1
    """torch intra-op threads for the DMP-alone and FK timings"""
    seed: int = 0
    """random seed"""


def median_time(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after one warm-up call."""
    return interleaved({"f": fn}, repeats)["f"]


def interleaved(fns: dict, repeats: int) -> dict:
    """Median (key ``k``) and minimum (key ``k_min``) wall time of each function, calling them
    in turn ``repeats`` times after a warm-up call each."""
    for fn in fns.values():
        fn()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    out = {k: float(np.median(v)) for k, v in times.items()}
    return out | {f"{k}_min": float(np.min(v)) for k, v in times.items()}


def make_skill(dt: float, horizon: float) -> tuple[DMP, ParamLayout, torch.Tensor]:
    """A hitting DMP imitating a quintic swing, its layout and the nominal ω (hockey-like)."""
    duration = 0.8
    goal = torch.tensor([0.6, 0.9, 0.4, -0.8, 0.6, 0.0, 0.8], dtype=torch.float64)
    goal_vel = 0.4 * VELOCITY_LIMITS * torch.tensor([1, 1, 0, 1, 0, 1, 0.0])
    n = round(duration / dt) + 1
    s = (torch.arange(n, dtype=torch.float64) * dt / duration)[:, None]
    d, v = goal - HOME, goal_vel * duration
    demo = HOME + (10 * d - 4 * v) * s**3 + (-15 * d + 7 * v) * s**4 + (6 * d - 3 * v) * s**5
    dmp = DMP(7, 25, duration=duration, dt=dt, horizon=horizon)
    dmp.weights = dmp.imitate(demo)
    layout = ParamLayout([("goal", 7), ("goal_vel", 7), ("tau", 1)])
    omega = layout.join({"goal": goal, "goal_vel": goal_vel, "tau": torch.tensor([1.1])})
    return dmp, layout, omega.double()


def hockey_like_scene() -> mujoco.MjModel:
    """The arm with a stick on the tool site, a table and two sliding pucks (contacts)."""
    spec = arm_spec()
    stick = spec.body("link7").add_body(name="stick", pos=[0, 0, 0.045], gravcomp=1.0)
    stick.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0, 0, 0.5], size=[0.02, 0, 0], mass=0.3
    )
    spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX, pos=[1.5, 0, 0.05], size=[1.2, 1.0, 0.05]
    )
    for name, x in (("puck_ctrl", 0.9), ("puck_target", 1.8)):
        puck = spec.worldbody.add_body(name=name, pos=[x, 0.3, 0.125])
        puck.add_freejoint(name=f"{name}_free")
        puck.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.04, 0.02, 0], mass=0.2)
    return spec.compile()


def bench_scene(args: Args, model: mujoco.MjModel) -> dict:
    """(a), (b), (c) on one model; returns the three median times and the ok count."""
    h = model.opt.timestep
    dmp, layout, omega0 = make_skill(h, args.steps * h)
    omega = omega0 + 0.02 * torch.randn(args.episodes, layout.dim, dtype=torch.float64)
    executor = Executor(model, n_threads=args.threads)

    # (a) ω -> executed states.
    def project_path():
        p = layout.split(omega)
        pos, vel, _ = dmp.trajectory(
            HOME, torch.zeros(7), p["goal"], p["goal_vel"], p["tau"], acceleration=False
        )
        return executor.run(pos, vel)

    result = project_path()
    n_ok = int(result.ok.sum())

    # (a) split in the same calls: the time spent inside mujoco.rollout and the rest (DMP,
    # limit checks, controls, divergence checks, tensors). Robust where (a) / (b) is not: it
    # compares within one call, so the rollout threads' scheduling noise cancels.
    inner = executor._rollout.rollout  # the executor's own pool (private; bench only)
    inside: list[float] = []

    def timed_rollout(*a, **k):
        t0 = time.perf_counter()
        out = inner(*a, **k)
        inside.append(time.perf_counter() - t0)
        return out

    executor._rollout.rollout = timed_rollout
    split_total = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        project_path()
        split_total.append(time.perf_counter() - t0)
    executor._rollout.rollout = inner
    overhead = np.asarray(split_total) - np.asarray(inside)
    split = {
        "overhead": float(np.median(overhead)),
        "overhead_ratio": float(np.median(np.asarray(split_total) / np.asarray(inside))),
    }

    # Precomputed inputs for (b) and (c): the same controls and initial states as in (a).
    p = layout.split(omega)
    pos, vel, _ = dmp.trajectory(HOME, torch.zeros(7), p["goal"], p["goal_vel"], p["tau"])
    ctrl = executor.controls(pos, vel)  # B x (steps + 1) x nu
    init = executor.initial_state(pos[:, 0], vel[:, 0]).numpy()
    datas = [mujoco.MjData(model) for _ in range(max(args.threads, 1))]
    pool = mj_rollout.Rollout(nthread=args.threads if args.threads > 1 else 0)

    def raw_rollout():
        return pool.rollout(model, datas, init, ctrl)

    nstate = executor.nstate
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)

    def python_loop():
        out = np.empty((ctrl.shape[0], ctrl.shape[1], nstate))
        sens = np.empty((ctrl.shape[0], ctrl.shape[1], model.nsensordata))
        for b in range(ctrl.shape[0]):
            mujoco.mj_setState(model, data, init[b], full)
            for i in range(ctrl.shape[1]):
                data.ctrl[:] = ctrl[b, i]
                mujoco.mj_step(model, data)
                mujoco.mj_getState(model, data, out[b, i], full)
                sens[b, i] = data.sensordata
        return out, sens

    datas1 = [mujoco.MjData(model)]
    pool1 = mj_rollout.Rollout(nthread=0)

    def raw_rollout_1thread():
        return pool1.rollout(model, datas1, init, ctrl)

    # Same physics and sensors in all paths.
    st_raw, sd_raw = raw_rollout()
    np.testing.assert_allclose(result.state[:, 1:].numpy(), st_raw[:, :-1], atol=1e-12)
    np.testing.assert_allclose(result.sensordata.numpy(), sd_raw, atol=1e-12)
    st_loop, sd_loop = python_loop()
    np.testing.assert_allclose(st_loop, st_raw, atol=1e-12)
    np.testing.assert_allclose(sd_loop, sd_raw, atol=1e-12)

    # Interleaved repetitions, so that load from other processes hits all paths alike.
    times = interleaved(
        {"a": project_path, "b": raw_rollout, "c": python_loop, "b1": raw_rollout_1thread},
        args.repeats,
    )
    executor.close()
    pool.close()
    return {**times, **split, "ok": n_ok, "steps": int(ctrl.shape[1])}


def main(args: Args) -> dict:
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.torch_threads)
    arm = arm_spec().compile()
    h = arm.opt.timestep
    scenes = {"arm": bench_scene(args, arm), "hockey_like": bench_scene(args, hockey_like_scene())}
    dmp, _, _ = make_skill(h, args.steps * h)

    # DMP alone and FK.
    torch.set_num_threads(args.dmp_threads)
    dev = torch.device(args.device)
    dmp_big = DMP(7, 25, duration=0.8, dt=h, horizon=(args.dmp_steps - 1) * h, device=dev)
    dmp_big.weights = dmp.weights.to(dev)
    gen = torch.Generator().manual_seed(args.seed)
    g = (HOME + 0.1 * torch.randn(args.dmp_batch, 7, generator=gen, dtype=torch.float64)).to(dev)
    tau = (1.0 + 0.1 * torch.rand(args.dmp_batch, generator=gen, dtype=torch.float64)).to(dev)
    zeros = torch.zeros(7, dtype=torch.float64, device=dev)

    def dmp_alone():
        out = dmp_big.trajectory(HOME.to(dev), zeros, g, zeros, tau)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        return out

    t_dmp = median_time(dmp_alone, args.repeats)
    kin = Kinematics(device=dev)
    q = (torch.rand(args.fk_configs, 7, generator=gen, dtype=torch.float64) - 0.5).to(dev)

    def fk():
        out = kin.forward(q)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        return out

    t_fk = median_time(fk, args.repeats)

    figures = {
        "bench": "execution",
        "episodes": args.episodes,
        "steps": scenes["arm"]["steps"],
        "threads": args.threads,
        "torch_threads": args.torch_threads,
        "dmp_threads": args.dmp_threads,
    }
    for name, r in scenes.items():
        figures.update(
            {
                f"{name}_ok": r["ok"],
                f"{name}_a_project_s": round(r["a"], 4),
                f"{name}_b_raw_rollout_s": round(r["b"], 4),
                f"{name}_c_python_loop_s": round(r["c"], 4),
                f"{name}_b1_rollout_1thread_s": round(r["b1"], 4),
                f"{name}_a_over_b": round(r["a"] / r["b"], 3),
                f"{name}_c_over_a": round(r["c"] / r["a"], 2),
                f"{name}_a_over_b_min": round(r["a_min"] / r["b_min"], 3),
                f"{name}_a_overhead_s": round(r["overhead"], 4),
                f"{name}_a_over_its_rollout": round(r["overhead_ratio"], 3),
                f"{name}_c_over_a_min": round(r["c_min"] / r["a_min"], 2),
                f"{name}_c_over_b1": round(r["c"] / r["b1"], 2),
                f"{name}_b1_over_b": round(r["b1"] / r["b"], 2),
            }
        )
    figures.update(
        {
            "dmp_batch": args.dmp_batch,
            "dmp_steps": dmp_big.n_steps,
            "dmp_s": round(t_dmp, 4),
            "fk_configs": args.fk_configs,
            "fk_s": round(t_fk, 4),
            "device": str(dev),
        }
    )
    print(
        f"{args.episodes} episodes x {scenes['arm']['steps']} steps, {args.threads} rollout "
        f"threads, {args.torch_threads} torch threads ({args.dmp_threads} for DMP / FK alone)"
    )
    print(f"{'model':12s} {'path':32s} {'median s':>9s} {'min s':>8s}   relative (median)")
    for name, r in scenes.items():
        rows = [
            ("(a) ω -> DMP -> Executor.run", "a", f"{r['a'] / r['b']:.3f} x (b)"),
            ("(b) raw mujoco.rollout", "b", "1.000 x (b)"),
            ("(c) Python mj_step loop", "c", f"{r['c'] / r['a']:.2f} x (a)"),
            (
                "(b1) raw rollout, 1 thread",
                "b1",
                f"(c)/(b1) {r['c'] / r['b1']:.2f}, (b1)/(b) {r['b1'] / r['b']:.2f}",
            ),
        ]
        for path, key, rel in rows:
            print(f"{name:12s} {path:32s} {r[key]:9.4f} {r[key + '_min']:8.4f}   {rel}")
        print(
            f"{'':12s} (a) outside its rollout call: {1e3 * r['overhead']:.1f} ms, "
            f"(a) / its rollout {r['overhead_ratio']:.3f}"
        )
        print(f"{'':12s} ({r['ok']} of {args.episodes} episodes within limits)")
    print(f"{'':12s} {f'DMP {args.dmp_batch} x {dmp_big.n_steps} x 7':32s} {t_dmp:9.4f}   {dev}")
    print(f"{'':12s} {f'FK {args.fk_configs} configurations':32s} {t_fk:9.4f}   {dev}")
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main(tyro.cli(Args))
